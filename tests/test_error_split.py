"""benchmarks/error_split.py: the MSE split is exact and puts a known error in its own part."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from error_split import main, split_error, typed_trajectories   # noqa: E402
sys.path.pop(0)

T = 200
TARGET = 20 + 10 * np.sin(2 * np.pi * np.arange(T) * 0.1 / 4.0)                 # (T,) a 4 s sine


def _parts(s):
    return s["sensor"] + s["offset2"] + s["lag"] + s["oscillation"]


def test_a_pure_offset_is_offset():
    s = split_error(TARGET + 1.5, TARGET + 1.5, TARGET)
    assert s["offset2"] == pytest.approx(2.25) and s["offset_deg"] == pytest.approx(1.5)
    assert s["lag"] == pytest.approx(0, abs=1e-9) and s["oscillation"] == pytest.approx(0, abs=1e-9)


def test_a_pure_delay_is_lag():
    late = np.interp(np.arange(T) - 3, np.arange(T), TARGET)                     # 0.3 s behind, 5 whole periods
    s = split_error(late, late, TARGET, skip=1)
    assert s["lag_s"] == pytest.approx(0.3) and s["oscillation"] < 1e-9
    assert s["lag"] + s["offset2"] == pytest.approx(s["mse"]) and s["lag"] > 0.95 * s["mse"]


def test_ringing_is_oscillation_and_sensor_noise_is_sensor():
    rng = np.random.default_rng(0)
    true = TARGET + 0.8 * np.sin(2 * np.pi * np.arange(T) * 0.1 / 0.3)          # fast ringing
    measured = true + rng.normal(0, 0.5, T)
    s = split_error(measured, true, TARGET)
    assert _parts(s) == pytest.approx(s["mse"])                                 # exact
    assert s["sensor"] == pytest.approx(s["mse"] - np.mean((true[1:] - TARGET[1:]) ** 2))
    assert s["oscillation"] > 0.9 * (s["mse"] - s["sensor"]) and s["offset2"] < 0.01


def test_the_types_stay_inside_the_range():
    for kind, trajs in typed_trajectories(0.0, 40.0).items():
        assert len(trajs) == 2, kind
        for tr in trajs:
            assert tr.angle_deg.min() >= 0.0 and tr.angle_deg.max() <= 40.0, (kind, tr.name)


def test_a_run_of_another_version_is_one_line_not_a_traceback(tmp_path, monkeypatch, capsys):
    (tmp_path / "config.json").write_text('{"train": {"nope": 1}}')
    monkeypatch.setattr(sys, "argv", ["error_split.py", "--run", str(tmp_path)])
    with pytest.raises(SystemExit) as e:
        main()
    err = capsys.readouterr().err
    assert e.value.code == 2 and "unknown config key 'train.nope'" in err and "Traceback" not in err


def test_a_controller_in_the_model_is_fed_the_decoded_observation():
    """in_model with a controller: it acts on the model's decoded observation, which is the angle reported."""
    from error_split import in_model
    from tracker_lite.config import make_config
    from tracker_lite.model.acting import ActingPolicy
    from tracker_lite.model import actor_critic as AC
    from tracker_lite.model import world_model as WM
    cfg = make_config("debug", {})
    d = WM.Dims.from_config(cfg)
    rng = np.random.default_rng(0)
    policy = ActingPolicy(cfg, WM.init_params(rng, d), AC.init_actor(rng, d, cfg), 1, 2, rng)
    seen = []

    class Recorder:
        def reset(self):
            seen.clear()

        def act(self, obs, tau):
            seen.append(np.array(obs))
            return np.array([120.0, 30.0])

    traj = typed_trajectories(0.0, 40.0)["ramps"][0]
    angle, reward, effort = in_model(policy, traj, np.array([10.0, 0.0, 0.0, 0.0]), Recorder())
    assert angle.shape == (traj.n_steps,) and np.all(np.isfinite(angle))
    assert len(seen) == traj.n_steps - 1 and seen[0][0] == 10.0
    np.testing.assert_allclose([o[0] for o in seen[1:]], angle[1:-1])          # the decoded angle fed back
    assert reward <= effort <= 0.0
    a_angle, a_reward, _ = in_model(policy, traj, np.array([10.0, 0.0, 0.0, 0.0]))   # the run's own actor
    assert np.all(np.isfinite(a_angle)) and a_reward <= 0.0
