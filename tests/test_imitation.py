"""The imitation baseline: donkeycar's categorical CNN, trained on a real sim-expert tub,
loaded by the car from models/imitation.l2dw, and driven through the real vehicle loop."""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from donkey_l2d import channels as ch
from donkey_l2d._donkeycar import import_donkeycar
from donkey_l2d.agents import PolicyContext, load_policy, make_learner, policy_names
from donkey_l2d.agents.imitation import cli
from donkey_l2d.agents.imitation.config import ImitationConfig
from donkey_l2d.agents.imitation.data import load_demonstrations
from donkey_l2d.agents.imitation.network import (
    STEERING_BINS,
    THROTTLE_BINS,
    bin_centres,
    crop,
    new_network,
    to_bins,
    to_input,
)
from donkey_l2d.agents.imitation.policy import ImitationPolicy
from donkey_l2d.agents.imitation.train import train_imitation
from donkey_l2d.carfolder import create_car
from donkey_l2d.protocol.weights import pack_weights, read_weights_header, unpack_weights
from donkey_l2d.tasks import get_task
from donkey_l2d.tubs import find_tubs, read_image, read_tub
from donkey_l2d.vehicle import drive

SPEED, STEER = get_task("speed"), get_task("steer")
EXPERT_STEPS = 240  #: one lap of Track 1 is ~240 steps at 0.5 m/s; the fast expert drives more


class _Cfg:
    SIM = True
    SIM_TRACK = "1"
    L2D_TASK = "speed"
    L2D_WARMUP_STEPS = 0
    L2D_MAX_EPISODE_STEPS = EXPERT_STEPS


@pytest.fixture(scope="module")
def expert_tub(tmp_path_factory) -> Path:
    """One real episode of the sim expert, Task 3 (speed), recorded by the l2d vehicle."""
    car = tmp_path_factory.mktemp("expert-car")
    result = drive(_Cfg(), model="expert", episodes=1, car_path=car, quiet=True)
    (tub,) = result.tubs
    return tub


@pytest.fixture(scope="module")
def trained(expert_tub, tmp_path_factory):
    """(summary, weights file in a car's models folder): 8 epochs on the expert's tub
    (about 5 s on one core)."""
    car = tmp_path_factory.mktemp("imitation-car")
    out = car / "models" / "imitation.l2dw"
    summary = train_imitation([expert_tub], out, task="speed", epochs=8, batch=16,
                              progress=False, config=ImitationConfig(patience=8))
    return summary, out


def _frames(tub: Path, n: int) -> np.ndarray:
    records, _ = read_tub(tub)
    return np.stack([read_image(tub, r) for r in records[:n]])


# --- the network ---------------------------------------------------------------------------
def test_network_is_donkeycars_categorical_cnn_on_the_cropped_frame():
    net = new_network(seed=0)
    convs = [m for m in net.convs if hasattr(m, "kernel_size")]
    assert [(c.out_channels, c.kernel_size[0], c.stride[0]) for c in convs] == [
        (24, 5, 2), (32, 5, 2), (64, 5, 2), (64, 3, 1), (64, 3, 1)]
    dense = [m for m in net.dense if hasattr(m, "out_features")]
    assert [(d.in_features, d.out_features) for d in dense] == [(64 * 3 * 13, 100), (100, 50)]
    assert [m.p for m in net.dense if hasattr(m, "p")] == [0.1, 0.1]
    x = to_input(crop(np.full((4, 120, 160, 3), 255, np.uint8)))
    assert x.shape == (4, 3, 80, 160) and float(x.max()) == 1.0
    steering, speed = net(x)
    assert steering.shape == (4, STEERING_BINS) == (4, 15)
    assert speed.shape == (4, THROTTLE_BINS) == (4, 20)


def test_bins_cover_minus_one_to_one_with_straight_ahead_exact():
    centres = bin_centres(15)
    assert centres[0] == -1.0 and centres[-1] == 1.0 and centres[7] == 0.0
    assert np.array_equal(to_bins(centres, 15), np.arange(15))
    assert np.array_equal(to_bins(bin_centres(20), 20), np.arange(20))
    assert list(to_bins(np.array([-5.0, 5.0, 0.07, 0.08]), 15)) == [0, 14, 7, 8]


# --- training on a real expert tub ------------------------------------------------------------
def test_training_on_an_expert_tub_lowers_the_loss_and_writes_its_files(trained, expert_tub):
    summary, out = trained
    history = summary["history"]
    assert summary["records"] == EXPERT_STEPS and summary["sources"] == {"pilot": EXPERT_STEPS}
    assert summary["val_records"] == round(0.1 * EXPERT_STEPS)
    chance = 0.5 * np.log(15) + 0.5 * np.log(20)  # 2.85: both heads uniform
    assert history[0]["train/loss"] < chance + 0.3  # an epoch's mean: it falls within epoch 1
    assert history[-1]["train/loss"] < 0.7 * history[0]["train/loss"], history
    assert summary["best"]["val/loss"] < min(history[0]["val/loss"], 0.5 * chance), history
    assert summary["best"]["train/steering_acc"] > 1 / 15
    saved = json.loads(out.with_suffix(".json").read_text())
    assert saved["config"]["task"] == "speed" and saved["best_epoch"] == summary["best_epoch"]
    assert saved["tub_tasks"] == {"speed": 1} and saved["tub_models"] == {"expert": 1}
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert read_weights_header(out.read_bytes()).agent == "imitation"


def test_weights_round_trip_into_the_car_side_policy(trained):
    _, out = trained
    policy, agent = load_policy(str(out), PolicyContext(task=SPEED))
    assert agent == "imitation" and isinstance(policy, ImitationPolicy) and policy.version == 1
    _, tensors = unpack_weights(out.read_bytes(), expected_agent="imitation",
                                expected_spec=ImitationPolicy().spec())
    state = policy.net.state_dict()
    assert all(np.array_equal(state[k[len("net."):]].numpy(), v) for k, v in tensors.items())
    fresh = ImitationPolicy(task=SPEED)
    assert not np.array_equal(fresh.net.convs[0].weight.detach().numpy(),
                              tensors["net.convs.0.weight"])


def test_weights_that_do_not_fit_are_refused_by_name(trained, tmp_path):
    _, tensors = unpack_weights(trained[1].read_bytes())
    tensors["net.steering.weight"] = np.zeros((9, 50), np.float32)
    bad = tmp_path / "bad.l2dw"
    bad.write_bytes(pack_weights(tensors, agent="imitation", policy_version=1,
                                 config_hash="t"))
    with pytest.raises(ValueError, match="net.steering.weight"):
        load_policy(str(bad), PolicyContext(task=SPEED))


def test_act_returns_bin_centres_that_follow_the_expert(trained, expert_tub):
    policy, _ = load_policy(str(trained[1]), PolicyContext(task=SPEED))
    records, _ = read_tub(expert_tub)
    frames = _frames(expert_tub, len(records))
    actions = np.array([policy.act(f, 0.5, policy.initial_state())[0] for f in frames])
    assert set(actions[:, 0]) <= set(bin_centres(15)) and set(actions[:, 1]) <= set(bin_centres(20))
    assert np.all(np.abs(actions) <= 1.0)
    expert = np.array([r[ch.PILOT_ANGLE] for r in records])
    # better than the best constant steering: it reads the track from the image
    assert np.abs(actions[:, 0] - expert).mean() < np.abs(expert - np.median(expert)).mean()
    steer_only = ImitationPolicy(task=STEER)
    steer_only.load_weights(unpack_weights(trained[1].read_bytes())[1], 1)
    assert steer_only.act(frames[0], 0.5, steer_only.initial_state())[0][1] == 0.0
    with pytest.raises(ValueError, match="120x160"):
        policy.act(np.zeros((60, 80, 3), np.uint8), 0.5, policy.initial_state())


# --- clear errors ----------------------------------------------------------------------------
def test_no_tubs_and_paths_that_are_not_tubs_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="no tubs given"):
        train_imitation([], tmp_path / "m.l2dw", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="is not a donkeycar tub"):
        train_imitation([tmp_path / "empty"], tmp_path / "m.l2dw", progress=False)
    with pytest.raises(ValueError, match="does not exist"):
        find_tubs([tmp_path / "nowhere"])
    assert not (tmp_path / "m.l2dw").exists()


def test_too_few_records_is_a_clear_error(expert_tub, tmp_path):
    with pytest.raises(ValueError, match=f"only {EXPERT_STEPS} usable records.*at least 1000"):
        train_imitation([expert_tub], tmp_path / "m.l2dw", progress=False,
                        config=ImitationConfig(min_records=1000))


def _person_tub(path: Path, shape=(120, 160, 3), modes=("user", "user", "local")):
    """A tub as donkeycar's complete template records a person driving."""
    import_donkeycar()
    from donkeycar.parts.tub_v2 import Tub

    tub = Tub(str(path), inputs=["cam/image_array", "user/angle", "user/throttle", "user/mode"],
              types=["image_array", "float", "float", "str"])
    for i, mode in enumerate(modes):
        tub.write_record({"cam/image_array": np.full(shape, 40 * i, np.uint8),
                          "user/angle": -0.5 + 0.5 * i, "user/throttle": [0.25, -0.3, 1.0][i],
                          "user/mode": mode})
    tub.close()
    return path


def test_images_of_the_wrong_shape_are_a_clear_error(tmp_path):
    tub = _person_tub(tmp_path / "small", shape=(60, 80, 3))
    with pytest.raises(ValueError, match=r"image 0_cam_image_array_.*takes 120x160 RGB"):
        train_imitation([tub], tmp_path / "m.l2dw", progress=False)


def test_a_persons_tub_gives_user_angle_and_throttle_as_speed(tmp_path):
    tub = _person_tub(tmp_path / "person" / "tub_1")
    assert find_tubs([tmp_path / "person"]) == [tub.resolve()]  # a folder of tubs
    demos = load_demonstrations([tub], SPEED)
    assert demos.sources == {"user": 2} and demos.skipped == {"driven by an autopilot": 1}
    assert list(demos.steering) == [-0.5, 0.0]
    assert list(demos.speed) == pytest.approx([-0.5, -1.0])  # 2 t - 1; braking: slowest
    assert demos.frames.shape == (2, 80, 160, 3)
    assert list(load_demonstrations([tub], STEER).speed) == [0.0, 0.0]


# --- the car: manage.py drive --model imitation -----------------------------------------------
def test_registered_as_a_policy_only_agent():
    assert "imitation" in policy_names()
    with pytest.raises(ValueError, match="does not learn"):
        make_learner("imitation", SPEED)


def test_drive_model_imitation_refuses_a_trainer(trained):
    from donkey_l2d.config import ConfigError

    _, out = trained

    class WithBroker(_Cfg):
        L2D_BROKER_URL = "mqtt://127.0.0.1:1"

    with pytest.raises(ConfigError, match="does not learn"):
        drive(WithBroker(), model="imitation", episodes=1, car_path=out.parent.parent,
              quiet=True)


def test_drive_model_imitation_uses_the_cars_models_file(trained):
    _, out = trained
    car = out.parent.parent
    result = drive(_Cfg(), model="imitation", episodes=1, car_path=car, quiet=True)
    (episode,) = result.episodes
    # half the episode, about a lap of Track 1 (a random policy leaves it within ~30 steps)
    assert episode["steps"] >= EXPERT_STEPS // 2, episode
    records, meta = read_tub(result.tubs[0])
    assert meta["model"] == "imitation"
    assert {r[ch.POLICY_VERSION] for r in records} == {1}
    setpoints = np.array([r[ch.PILOT_SPEED] for r in records])
    actions = np.array([SPEED.speed_action(v) for v in setpoints])
    assert np.abs(actions[:, None] - bin_centres(20)[None]).min(axis=1).max() < 1e-5
    # it learned the expert's speed (1.1 m/s on average), not Task 1's 0.5 m/s
    assert setpoints.mean() > 0.8, setpoints.mean()


def test_manage_py_without_trained_weights_says_how_to_train(tmp_path):
    car = create_car(tmp_path / "mycar", quiet=True)
    res = subprocess.run([sys.executable, "manage.py", "drive", "--model=imitation", "--sim",
                          "--episodes=1"], cwd=car, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    (line,) = res.stderr.strip().splitlines()
    assert f"no trained weights at {car / 'models' / 'imitation.l2dw'}" in line
    assert "donkey-l2d train-imitation" in line
    assert not list((car / "data").glob("*"))


# --- the command line ----------------------------------------------------------------------------
def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="donkey-l2d")
    cli.add_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(list(argv))


def test_cli_trains_into_out_and_reports_errors_in_one_line(expert_tub, tmp_path, capsys):
    defaults = _args("train-imitation", "tub")
    assert (defaults.out, defaults.task, defaults.epochs) == ("models/imitation.l2dw", "speed", 20)
    out = tmp_path / "models" / "imitation.l2dw"
    args = _args("train-imitation", str(expert_tub.parent), "--out", str(out), "--task", "steer",
                 "--epochs", "1", "--batch", "64", "--lr", "0.002", "--seed", "3")
    assert cli.run(args) == 0
    assert "best epoch 1/1" in capsys.readouterr().out
    saved = json.loads(out.with_suffix(".json").read_text())["config"]
    assert (saved["task"], saved["batch"], saved["lr"], saved["seed"]) == ("steer", 64, 0.002, 3)
    assert cli.run(_args("train-imitation", str(tmp_path / "models"))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("donkey-l2d train-imitation: error:")

