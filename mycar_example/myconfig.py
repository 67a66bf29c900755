"""
My car's settings: anything here overrides config.py.

This example car is set up for the embedded simulator, so it drives without a car:
    cd mycar_example && python manage.py drive --model expert --episodes 1
On a real car, delete the SIM line (or set SIM = False) and set the camera, odometry and
PWM settings below.
"""

SIM = True
SIM_TRACK = "1"

# """ 
# My CAR CONFIG 

# This file is read by your car application's manage.py script to change the car
# performance

# If desired, all config overrides can be specified here. 
# The update operation will not touch this file.
# """

# import os
# 
# # --- paths ---------------------------------------------------------------------------------
# CAR_PATH = PACKAGE_PATH = os.path.dirname(os.path.realpath(__file__))
# DATA_PATH = os.path.join(CAR_PATH, "data")      # one tub per episode lands here
# MODELS_PATH = os.path.join(CAR_PATH, "models")  # policy weights from the trainer
# 
# # --- simulator (no car needed) ---------------------------------------------------------------
# SIM = False            # True: the embedded simulator stands in for camera, motors and T265
# SIM_TRACK = "1"        # "1", "2", "3" (the L2D tracks) or "random:<seed>"
# SIM_SEED = 0           # seeds lighting, trim, friction and the random policy
# SIM_REALTIME = False   # True: pace the sim at DRIVE_LOOP_HZ; False: as fast as the CPU allows
# SIM_RESET_S = 0.0      # after leaving the track the sim car stands still this long, as while a
#                        # person puts a real car back (wall-clock benchmarks: 10)
# 
# # --- episodes and task -----------------------------------------------------------------------
# L2D_MODEL = "random"           # default policy for `manage.py drive` (--model overrides it)
# L2D_MODEL_PRESET = None        # the agent's preset, as the trainer's --preset (None: the
#                                # agent's default, e.g. Dreamer "cpu"); it fixes network sizes
# L2D_TASK = "steer"             # "steer" (Task 1: hold 0.5 m/s, learn steering) or
#                                # "speed" (Task 3: the policy sets speed too, reward ~ speed)
# L2D_MAX_EPISODE_STEPS = 1000   # time limit per episode (a truncation, not a terminal state)
# L2D_WARMUP_STEPS = 20          # steps standing still before each episode (not recorded)
# L2D_CAR_ID = "car1"            # names this car on the MQTT broker: l2d/<car id>/...
# DRIVE_LOOP_HZ = 20             # control rate of the real L2D car
# 
# # --- PD speed controller: speed set-point + measured speed -> throttle ----------------------------
# # The paper's incremental law throttle += KP*e + KD*(e - e_prev), from PD_START_THROTTLE,
# # per control step; clamped to [PD_MIN_THROTTLE, PD_MAX_THROTTLE] with anti-windup.
# PD_KP = 0.005
# PD_KD = 0.05
# PD_START_THROTTLE = 0.15
# PD_MIN_THROTTLE = 0.0
# PD_MAX_THROTTLE = 0.35         # safety cap; raise it for Task 3 once the car behaves
# 
# # --- disengagement detector: off-track from the camera frame -------------------------------------
# # A pixel is dark when R, G and B are all below DETECTOR_DARK_LEVEL; the car is off the track
# # when less than DETECTOR_MIN_DARK_FRACTION of the region of interest (the bottom
# # DETECTOR_ROWS rows minus DETECTOR_SIDE_MARGIN px each side) is dark for DETECTOR_DEBOUNCE
# # frames in a row. Tune for your floor with `donkey-l2d calibrate-detector <tub>`.
# DETECTOR_ROWS = 20
# DETECTOR_SIDE_MARGIN = 20
# DETECTOR_DARK_LEVEL = 70
# DETECTOR_MIN_DARK_FRACTION = 0.10
# DETECTOR_DEBOUNCE = 2
# 
# # --- odometry: speed (and pose) for the PD controller ---------------------------------------------
# L2D_ODOMETRY = "t265"          # "t265" (Intel RealSense T265; needs librealsense 2.53.1) or
#                                # "wheel" (donkeycar's wheel-encoder odometry)
# WHEELBASE_M = 0.175            # HSP 94186
# 
# # --- buttons: start an episode / disengage by hand ------------------------------------------
# # Web controller (http://<car>.local:8887): buttons w1..w5.
# WEB_CONTROL_PORT = 8887
# L2D_START_BUTTON = "w1"
# L2D_STOP_BUTTON = "w2"
# L2D_USE_JOYSTICK = False       # a PS4-style joystick: start/stop buttons below
# L2D_JOYSTICK_START_BUTTON = "cross"
# L2D_JOYSTICK_STOP_BUTTON = "circle"
# 
# # --- camera (real car) ----------------------------------------------------------------------
# CAMERA_TYPE = "PICAM"          # PICAM, WEBCAM, CVCAM or MOCK
# IMAGE_W = 160
# IMAGE_H = 120
# IMAGE_DEPTH = 3
# CAMERA_FRAMERATE = 20
# CAMERA_VFLIP = False
# CAMERA_HFLIP = False
# CAMERA_INDEX = 0
# 
# # --- actuators (real car): servo + ESC through a PCA9685 ---------------------------------------
# DRIVE_TRAIN_TYPE = "PWM_STEERING_THROTTLE"
# PWM_STEERING_THROTTLE = {
#     "PWM_STEERING_PIN": "PCA9685.1:40.1",
#     "PWM_STEERING_SCALE": 1.0,
#     "PWM_STEERING_INVERTED": False,
#     "PWM_THROTTLE_PIN": "PCA9685.1:40.0",
#     "PWM_THROTTLE_SCALE": 1.0,
#     "PWM_THROTTLE_INVERTED": False,
#     "STEERING_LEFT_PWM": 460,
#     "STEERING_RIGHT_PWM": 290,
#     "THROTTLE_FORWARD_PWM": 500,
#     "THROTTLE_STOPPED_PWM": 370,
#     "THROTTLE_REVERSE_PWM": 220,
# }
# 
# # --- link to the trainer (donkey-l2d-trainer on your workstation) ----------------------------
# # With a broker the car ships each episode to the trainer and drives with the weights it sends
# # back. Credentials live here, never on the command line.
# L2D_BROKER_URL = ""            # e.g. "mqtt://192.168.1.20:1883" ("mqtts://" for TLS); --broker
# L2D_BROKER_USERNAME = ""
# L2D_BROKER_PASSWORD_FILE = ""  # a file whose first line is the password
# L2D_BROKER_TLS_CA = ""         # CA certificate for mqtts://
# TRAIN_WHILE_DRIVING = False    # True: drive the next episode with the weights at hand while the
#                                # trainer trains (swap at the next episode; with --continuous the
#                                # trainer trains between episodes too); False: wait for them
# L2D_DRIVE_AHEAD = 1            # TRAIN_WHILE_DRIVING: start an episode only while at most this many
#                                # of this car's episodes await training (more: wait for the trainer)
# L2D_RESEND_AFTER_S = 30.0      # re-send an episode the trainer has not acked after this long
# L2D_MAX_MESSAGE_MB = 64        # largest episode or weights message sent or accepted (MiB)
