"""The car's episode states, apart from the episode manager that steps through them: the
wire's status messages name them too, and the protocol must not import a car part."""

import enum


class State(enum.StrEnum):
    WAITING_WEIGHTS = "waiting_weights"  #: the policy has no weights yet
    READY = "ready"  #: car at the start, waiting for the start signal (auto in the sim)
    WARMUP = "warmup"  #: standing still while sensors settle; not recorded
    DRIVING = "driving"
    ENDED = "ended"  #: one loop: the recorder closes the episode
    UPLOADING = "uploading"  #: the episode is handed to the link (non-blocking)
