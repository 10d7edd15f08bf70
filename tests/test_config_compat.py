"""A run directory written with earlier config keys still loads, or is refused with a message."""
from __future__ import annotations

import pytest

from tracker_lite.config import ConfigError, from_dict, make_config, to_dict, with_overrides


def _old_layout(cfg) -> dict:
    """`to_dict` of `cfg` in the layout run directories had before the finetune section."""
    d = to_dict(cfg)
    ft = d.pop("finetune")
    d["train"]["recent_fraction"] = ft["this_fitting_share"]
    d["ac"]["start_recent"] = ft["start_in_this_fitting"]
    d["model"]["fitting_input"], d["model"]["fitting_gain"] = ft["fitting_input"], ft["fitting_gain"]
    d["train"]["mean_action_share"] = 0.0
    d["model"]["unimix"] = 0.0
    return d


def test_an_old_fine_tune_config_loads_with_its_knobs_in_the_finetune_section():
    cfg = make_config("finger+finetune")
    back = from_dict(_old_layout(cfg))
    assert back.finetune == cfg.finetune and back.finetune.fitting_input and back.finetune.this_fitting_share == 0.5
    assert to_dict(back) == to_dict(cfg)


def test_the_keys_earlier_names_still_work_in_set():
    cfg = with_overrides(make_config(), {"train.recent_fraction": "0.25", "model.fitting_input": "true"})
    assert cfg.finetune.this_fitting_share == 0.25 and cfg.finetune.fitting_input


@pytest.mark.parametrize("key,value", [("train.mean_action_share", 0.5), ("model.unimix", 0.01)])
def test_a_dropped_key_off_its_default_is_refused_with_a_message(key, value):
    d = _old_layout(make_config())
    sec, name = key.split(".")
    d[sec][name] = value
    with pytest.raises(ConfigError, match=rf"{key}={value}.*train a new run"):
        from_dict(d)


def test_a_run_from_before_the_decoded_reward_keeps_its_reward_head():
    d = to_dict(make_config())
    assert d["ac"].pop("reward_source") == "decoded"
    assert from_dict(d).ac.reward_source == "head"                 # what that run imagined its rewards with


def test_the_decoded_reward_without_tau_is_refused_with_a_message():
    with pytest.raises(ConfigError, match=r"ac.reward_source.*condition_on_tau.*reward_source=head"):
        make_config("default", {"model.condition_on_tau": "false"})
    assert make_config("default", {"model.condition_on_tau": "false", "ac.reward_source": "head"}).ac.reward_source == "head"
