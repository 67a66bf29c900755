"""Vehicle memory channel names, defined once for parts, tubs, wire messages and the env.

donkeycar parts talk through named memory slots; a typo in a string silently creates a new
slot, so every module imports the names from here.
"""

#: camera frame, (120, 160, 3) uint8 RGB (donkeycar's own name)
CAM_IMAGE = "cam/image_array"
#: its shape (rows, columns, channels): donkeycar's default camera settings, and what the
#: detector strip, the policies and the trainer's checks are defined on
FRAME_SHAPE = (120, 160, 3)

#: odometry (T265, wheel encoders or the sim): speed in m/s, pose in metres/radians with the
#: origin at the episode's start position, tracker confidence 0..3 (T265 convention)
SPEED = "l2d/speed"
POSE_X = "l2d/pos_x"
POSE_Y = "l2d/pos_y"
YAW = "l2d/yaw"
CONFIDENCE = "l2d/confidence"
ODOMETRY = [SPEED, POSE_X, POSE_Y, YAW, CONFIDENCE]

#: policy output: steering in [-1, 1] (+ = right, donkeycar's "angle") and speed set-point m/s
PILOT_ANGLE = "pilot/angle"
PILOT_SPEED = "pilot/speed"
PILOT_FAILURE = "pilot/failure"  #: why the policy failed on a live frame (None: it did not)
#: PD controller output
PILOT_THROTTLE = "pilot/throttle"

#: what reaches the actuators (donkeycar's names)
ANGLE = "angle"
THROTTLE = "throttle"

#: donkeycar's own record keys, which its pilots, ``tubclean`` and ``makemovie`` read: what
#: the driver commanded (in an l2d episode the actuated command: the pilot drove, mode "local")
USER_ANGLE = "user/angle"
USER_THROTTLE = "user/throttle"
USER_MODE = "user/mode"
#: donkeycar's ``user/mode`` values: a person drove, the pilot steered, the pilot drove
MODE_USER, MODE_LOCAL_ANGLE, MODE_LOCAL = "user", "local_angle", "local"

#: sim ground truth (sim only: car-side parts must never read these)
SIM_PROGRESS = "sim/progress"
SIM_LAPS = "sim/laps"
SIM_OFF_TRACK = "sim/off_track"
SIM_LATERAL = "sim/lateral"
SIM_TRUTH = [SIM_PROGRESS, SIM_LAPS, SIM_OFF_TRACK, SIM_LATERAL]

#: episode bookkeeping (EpisodeManager outputs, recorded per step)
EPISODE_STATE = "l2d/episode_state"
EPISODE_DRIVING = "l2d/driving"
EPISODE_STEP = "l2d/step"
REWARD = "l2d/reward"
TERMINAL = "l2d/terminal"
TRUNCATED = "l2d/truncated"
EPISODE_ID = "l2d/episode_id"
EPISODE = [EPISODE_STATE, EPISODE_DRIVING, EPISODE_STEP, REWARD, TERMINAL, TRUNCATED, EPISODE_ID]
POLICY_VERSION = "l2d/policy_version"
OBS_TIME_MS = "l2d/obs_time_ms"

#: disengagement detector outputs
DISENGAGED = "l2d/disengaged"
DARK_FRACTION = "l2d/dark_fraction"

#: user inputs: start an episode, manual disengagement (web controller / joystick buttons)
USER_START = "l2d/user_start"
USER_STOP = "l2d/user_stop"

#: the car-trainer link
LINK_CONNECTED = "link/connected"
LINK_WEIGHTS_VERSION = "link/weights_version"
LINK_PENDING = "link/pending_episodes"
LINK_STATUS = "link/status"  #: a parts.link.LinkStatus, for the parts that wait on the trainer
