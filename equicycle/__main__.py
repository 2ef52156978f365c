"""``python -m equicycle``: the command line; a Ctrl-C at any moment ends with "aborted" and 130."""

import sys


def run() -> int:
    try:
        from equicycle.cli import main

        return main()
    except KeyboardInterrupt:  # between the imports and the CLI's own handling
        print("aborted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(run())
