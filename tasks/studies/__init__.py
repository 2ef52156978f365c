"""Studies: questions answered by composing the stages (generation, transformation, the rig).

A layer of its own, above the stages and below ``tasks/reproduce``: a study may import any stage and
the core; no stage imports a study, and a study never imports ``tasks/reproduce`` (the reproduce page
turns a study's typed result into its rows). Each study has one step, ``run(...)``, with a typed result:

- :mod:`tasks.studies.fuel_mtf` — paper C §4, fuel against the MTF components and the total:
  ``run`` = :func:`~tasks.studies.fuel_mtf.fuel_study` → :class:`~tasks.studies.fuel_mtf.FuelStudyResult`;
- :mod:`tasks.studies.recuperation` — outlook §1.5, P3's E_recup sweep on FASTSim's BEV, HEV and car:
  ``run`` = :func:`~tasks.studies.recuperation.recuperation_study` →
  :class:`~tasks.studies.recuperation.RecuperationStudy`;
- :mod:`tasks.studies.link` — outlook §1.5, the delay and loss a rig link can take:
  ``run`` = :func:`~tasks.studies.link.link_study` → :class:`~tasks.studies.link.LinkStudy`;
- :mod:`tasks.studies.envelope` — papers A and B, the hub dyno's envelope against paper B:
  :func:`~tasks.studies.envelope.run` → :class:`~tasks.studies.envelope.EnvelopeStudy`;
- :mod:`tasks.studies.downscaling` — issue 37, GTR 15's downscaling of the WLTC beside paper D's P3 at the same
  P_max: :func:`~tasks.studies.downscaling.run`.

The modules are imported on use (each pulls in the stages it composes).
"""
