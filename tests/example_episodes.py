"""Short episodes of the `example` agent in the sim, and their wire messages: what the
trainer tests feed a TrainerCore."""

from donkey_l2d.protocol.episode_archive import pack_episode
from donkey_l2d.vehicle import drive


class ShortEpisodes:
    SIM = True
    L2D_WARMUP_STEPS = 0
    L2D_MAX_EPISODE_STEPS = 60


def drive_tubs(car, episodes=3):
    return drive(ShortEpisodes(), model="example", episodes=episodes, car_path=car,
                 quiet=True).tubs


def episode_message(tub, version=0):
    return pack_episode(tub, car_id="car1", agent="example", policy_version=version)
