"""A calibrated twin of a user's own car and track, fitted from a few minutes of real driving.

Why: the sim knows only the three L2D tracks and the one L2D car; every user drives their own.
The same fitting code that regenerates the sim's calibration from the public L2D logs builds
a twin from a user's tubs, so the two are calibrated one way (issue 29).

- ``drives.py``: car tubs as arrays (poses, speed, commands, time), and writing such tubs
- ``l2d_logs.py``: the original L2D CSV logs as car tubs (``donkey-l2d twin import-l2d``)
- ``laps.py``: lap splitting, rigid drift alignment, the centerline, residuals, start pose
- ``dynamics.py``: the steering map and its delay, the speed response
- ``fit.py``: the twin file (``donkey-l2d twin fit``), a track entry of ``l2d_tracks.json``
"""
