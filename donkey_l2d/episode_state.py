"""The car's episode states, apart from the episode manager that steps through them: the
wire's status messages name them too, and the protocol must not import a car part."""

import enum


class State(enum.StrEnum):
    WAITING_WEIGHTS = "waiting_weights"  #: the policy has no weights yet
    READY = "ready"  #: car at the start, waiting for the start signal (auto in the sim)
    WARMUP = "warmup"  #: standing still while sensors settle; not recorded
    DRIVING = "driving"
    ENDED = "ended"  #: one loop: the recorder closes the episode


#: states in which the car's loop is busy driving: the car says so on its status topic, and a
#: trainer on the same machine leaves it a core then, and only then (``TrainerCore``)
BUSY_STATES = frozenset({State.WARMUP.value, State.DRIVING.value})
#: every episode state, as a car's status names it, and those in which the car stands still
EPISODE_STATES = frozenset(s.value for s in State)
IDLE_STATES = EPISODE_STATES - BUSY_STATES
#: the end reason of an episode whose policy failed on a live frame (the pilot dropped its
#: weights): its last record is the failure's step, straight at set-point 0, not the policy's
#: action, so a learner sees the steps before it (``tubs.load_episode``)
POLICY_FAILED = "policy_failed"
