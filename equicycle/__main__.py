import sys

from equicycle.cli import main

sys.exit(main())
