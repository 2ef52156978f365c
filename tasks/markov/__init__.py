"""The speed–acceleration Markov chain: transition probability matrices (``tpm``) per category.

Other modules of this package (generation) build on :mod:`tasks.markov.tpm`.
"""

from tasks.markov.tpm import DEAD_END_POLICY, TransitionMatrix, build_tpm, drive_states, forward_accel

__all__ = ["DEAD_END_POLICY", "TransitionMatrix", "build_tpm", "drive_states", "forward_accel"]
