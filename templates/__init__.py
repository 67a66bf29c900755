"""The donkeycar car templates of donkey-l2d (installed as the package ``donkey_l2d.templates``).

``l2d.py`` becomes a car's ``manage.py`` and ``cfg_l2d.py`` its ``config.py``.
"""
