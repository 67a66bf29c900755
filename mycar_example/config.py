"""
CAR CONFIG for an L2D car (donkey-l2d).

This file is read by manage.py. Do not edit it: put your changes in myconfig.py, which
overrides any setting here (donkeycar's convention). Every L2D setting is documented below.
"""

import os

# --- paths ---------------------------------------------------------------------------------
CAR_PATH = PACKAGE_PATH = os.path.dirname(os.path.realpath(__file__))
DATA_PATH = os.path.join(CAR_PATH, "data")      # one tub per episode lands here
MODELS_PATH = os.path.join(CAR_PATH, "models")  # policy weights from the trainer

# --- simulator (no car needed) ---------------------------------------------------------------
SIM = False            # True: the embedded simulator stands in for camera, motors and T265
SIM_TRACK = "1"        # "1", "2", "3" (the L2D tracks), "random:<seed>" or "file:mytrack.json"
                       # (a twin: donkey-l2d twin fit)
SIM_SEED = 0           # seeds lighting, trim, friction and the random policy
SIM_REALTIME = False   # True: pace the sim at DRIVE_LOOP_HZ; False: as fast as the CPU allows
SIM_LOOK = "room"      # the real camera's fisheye view of a sheet in a room; "clean": the old look
SIM_RESET_S = 0.0      # after leaving the track the sim car stands still this long, as while a
                       # person puts a real car back (wall-clock benchmarks: 10)

# --- episodes and task -----------------------------------------------------------------------
L2D_MODEL = "random"           # default policy for `manage.py drive` (--model overrides it)
L2D_MODEL_PRESET = None        # the agent's preset, as the trainer's --preset (None: the
                               # agent's default, e.g. Dreamer "cpu"); it fixes network sizes
L2D_TASK = "steer"             # "steer" (Task 1: hold 0.5 m/s, learn steering) or
                               # "speed" (Task 3: the policy sets speed too, reward ~ speed)
L2D_MAX_EPISODE_STEPS = 1000   # time limit per episode (a truncation, not a terminal state)
L2D_WARMUP_STEPS = 20          # steps standing still before each episode (not recorded); at
                               # its end the episode starts only if the odometry tracks and
                               # the detector sees the track (else one line says what to fix)
L2D_ODOMETRY_LOST_STEPS = 3    # odometry lost (speed NaN or confidence 0) this many steps in a
                               # row ends the episode truncated; lost steps pay 0
L2D_NOT_MOVING_STEPS = 60      # measured speed < 0.05 m/s this many steps in a row (3 s, the
                               # launch included) ends the episode truncated: stuck, ESC off
L2D_CAR_ID = "car1"            # names this car on the MQTT broker: l2d/<car id>/...
DRIVE_LOOP_HZ = 20             # control rate of the real L2D car

# --- PD speed controller: speed set-point + measured speed -> throttle ----------------------------
# The paper's incremental law throttle += KP*e + KD*(e - e_prev), from PD_START_THROTTLE,
# per control step; clamped to [PD_MIN_THROTTLE, PD_MAX_THROTTLE] with anti-windup.
PD_KP = 0.005
PD_KD = 0.05
PD_START_THROTTLE = 0.15
PD_MIN_THROTTLE = 0.0
PD_MAX_THROTTLE = 0.35         # safety cap; raise it for Task 3 once the car behaves
# `donkey-l2d step-test` measures the speed at a few throttles and suggests both values.

# --- disengagement detector: off-track from the camera frame -------------------------------------
# A pixel is dark when R, G and B are all below DETECTOR_DARK_LEVEL; the car is off the track
# when less than DETECTOR_MIN_DARK_FRACTION of the region of interest (the bottom
# DETECTOR_ROWS rows minus DETECTOR_SIDE_MARGIN px each side) is dark for DETECTOR_DEBOUNCE
# frames in a row. Tune for your floor: record an on-track tub with `python manage.py drive
# --manual`, then run `donkey-l2d calibrate-detector data/manual-<time>` in this folder.
DETECTOR_ROWS = 20
DETECTOR_SIDE_MARGIN = 20
DETECTOR_DARK_LEVEL = 70
DETECTOR_MIN_DARK_FRACTION = 0.10
DETECTOR_DEBOUNCE = 2

# --- odometry: speed (and pose) for the PD controller ---------------------------------------------
L2D_ODOMETRY = "t265"          # "t265" (Intel RealSense T265; needs librealsense 2.53.1) or
                               # "wheel" (donkeycar's wheel-encoder odometry, settings below)
WHEELBASE_M = 0.175            # HSP 94186
T265_DISCOVER_S = 10.0         # wait this long for a T265 that is still booting (a freshly
                               # powered T265 shows up as a Movidius device for a few seconds)
# Wheel encoder (L2D_ODOMETRY = "wheel"): donkeycar's BicyclePose reads these names.
ENCODER_TYPE = "GPIO"          # "GPIO" (a pin on the Pi), "arduino" (serial) or "MOCK" (tests)
ODOM_PIN = 13                  # GPIO: board pin of the encoder, donkeycar pin id style
ODOM_SERIAL = "/dev/ttyACM0"   # arduino: serial port of the microcontroller
ODOM_SERIAL_BAUDRATE = 115200
ENCODER_PPR = 20               # encoder ticks per revolution of the shaft it reads
ENCODER_DEBOUNCE_NS = 0        # ignore ticks closer than this (noisy optical encoders)
WHEEL_RADIUS = 0.0315          # m, of the wheel the encoder turns with: measure yours
TACHOMETER_MODE = 2            # 1: ticks only count forward; 2: the throttle's sign gives it
ODOM_SMOOTHING = 1             # readings averaged for the speed
ODOM_DEBUG = False
MOCK_TICKS_PER_SECOND = 100    # MOCK encoder: ticks per second at full throttle
MAX_STEERING_ANGLE = 0.4       # rad, tyre angle at full lock (BicyclePose's pose only)
ENCODER_STALL_S = 0.5          # no ticks this long while throttle >= PD_START_THROTTLE: the
                               # encoder is taken as dead, speed unknown, throttle 0

# --- buttons: start an episode / disengage by hand ------------------------------------------
# Web controller (http://<car>.local:8887): buttons w1..w5.
WEB_CONTROL_PORT = 8887
L2D_START_BUTTON = "w1"
L2D_STOP_BUTTON = "w2"
L2D_USE_JOYSTICK = False       # a joystick too: start/stop buttons below
L2D_JOYSTICK_START_BUTTON = "cross"
L2D_JOYSTICK_STOP_BUTTON = "circle"
# The joystick itself (donkeycar's names): in RL episodes it never drives the motor; in a
# manual drive its throttle is scaled by JOYSTICK_MAX_THROTTLE.
CONTROLLER_TYPE = "ps4"        # ps3, ps3sixad, ps4, nimbus, xbox, xboxswapped, wiiu, F710, rc3
JOYSTICK_DEVICE_FILE = "/dev/input/js0"
JOYSTICK_MAX_THROTTLE = 0.3
JOYSTICK_STEERING_SCALE = 1.0
JOYSTICK_THROTTLE_DIR = -1.0   # -1: pushing the stick forward is forward
JOYSTICK_DEADZONE = 0.01

# --- camera (real car) ----------------------------------------------------------------------
CAMERA_TYPE = "PICAM"          # PICAM (Pi camera, picamera2), CSIC (Jetson CSI), WEBCAM,
                               # CVCAM (OpenCV; frames are converted from BGR) or MOCK
IMAGE_W = 160                  # L2D's detector strip and policies need 160 x 120 x 3
IMAGE_H = 120
IMAGE_DEPTH = 3
BGR2RGB = False                # True: convert another camera's BGR frames to RGB
CSIC_CAM_GSTREAMER_FLIP_PARM = 0  # CSIC: 0 none, 2 flip vertically (donkeycar's values)
CAMERA_FRAMERATE = 20
CAMERA_VFLIP = False
CAMERA_HFLIP = False
CAMERA_INDEX = 0

# --- actuators (real car): servo + ESC through a PCA9685 ---------------------------------------
# A dict in myconfig.py replaces this whole dict: copy all of it. Older cars' I2C_SERVO
# settings (STEERING_CHANNEL, THROTTLE_CHANNEL, PCA9685_I2C_ADDR/BUSNUM, *_PWM) still work.
# Calibrate the pulses with `python calibrate.py drive` (donkeycar's web calibration page).
DRIVE_TRAIN_TYPE = "PWM_STEERING_THROTTLE"
PWM_STEERING_THROTTLE = {
    "PWM_STEERING_PIN": "PCA9685.1:40.1",
    "PWM_STEERING_SCALE": 1.0,
    "PWM_STEERING_INVERTED": False,
    "PWM_THROTTLE_PIN": "PCA9685.1:40.0",
    "PWM_THROTTLE_SCALE": 1.0,
    "PWM_THROTTLE_INVERTED": False,
    "STEERING_LEFT_PWM": 460,
    "STEERING_RIGHT_PWM": 290,
    "THROTTLE_FORWARD_PWM": 500,
    "THROTTLE_STOPPED_PWM": 370,
    "THROTTLE_REVERSE_PWM": 220,
}
DONKEY_GYM = False             # read by donkeycar's calibrate.py (this car is not its gym)
MAX_LOOPS = None               # read by donkeycar's calibrate.py: run until Ctrl-C

# --- link to the trainer (donkey-l2d-trainer on your workstation) ----------------------------
# With a broker the car ships each episode to the trainer and drives with the weights it sends
# back. Credentials live here, never on the command line.
L2D_BROKER_URL = ""            # e.g. "mqtt://192.168.1.20:1883" ("mqtts://" for TLS); --broker
L2D_BROKER_USERNAME = ""
L2D_BROKER_PASSWORD_FILE = ""  # a file whose first line is the password
L2D_BROKER_TLS_CA = ""         # CA certificate for mqtts://
TRAIN_WHILE_DRIVING = False    # True: drive the next episode with the weights at hand while the
                               # trainer trains (swap at the next episode; with --continuous the
                               # trainer trains between episodes too); False: wait for them
L2D_DRIVE_AHEAD = 1            # TRAIN_WHILE_DRIVING: start an episode only while at most this many
                               # of this car's episodes await training (more: wait for the trainer)
L2D_RESEND_AFTER_S = 30.0      # re-send an episode the trainer has not acked after this long
L2D_MAX_MESSAGE_MB = 64        # largest episode or weights message sent or accepted (MiB)
L2D_WEIGHTS_WAIT_S = 600.0     # stop the car, saying why, after waiting this long for weights
                               # (raise it if the trainer needs longer to train an episode)
L2D_PROBATION_STEPS = 20       # new weights are trusted (kept in models/, gone back to if later
                               # ones fail on a live frame) once they drove this many steps
