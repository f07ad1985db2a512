"""A model whose training data came from other settings of its environment is refused with
what differs and what to do (``elast_cli.common.check_trained_dynamics``)."""

import dataclasses
import json

import pytest

import envs
from elast_cli.common import CommandError, check_trained_dynamics


@pytest.fixture
def env():
    e = envs.make("BlockS")
    yield e
    e.close()


def write_fp(path, env_cfg):
    path.mkdir(parents=True, exist_ok=True)
    fp = {"env_id": "elast/BlockS-v0", "seed": 0}
    if env_cfg is not None:
        fp["env_cfg"] = env_cfg
    (path / "fingerprint.json").write_text(json.dumps(fp))


def test_other_env_settings_are_refused_and_the_same_pass(tmp_path, env):
    cfg = json.loads(json.dumps(dataclasses.asdict(env.unwrapped.cfg)))
    write_fp(tmp_path / "same", {**cfg, "data_policy": "another"})  # the data policy may differ
    check_trained_dynamics(tmp_path / "same", env, "elast/BlockS-v0")
    write_fp(tmp_path / "old", None)  # bundles from before fingerprints held the config
    check_trained_dynamics(tmp_path / "old", env, "elast/BlockS-v0")
    write_fp(tmp_path / "other", {**cfg, "image_size": 32})
    with pytest.raises(CommandError) as e:
        check_trained_dynamics(tmp_path / "other", env, "elast/BlockS-v0")
    msg = str(e.value)
    assert "image_size=32" in msg and f"image_size={cfg['image_size']}" in msg
    assert "elast collect BlockS" in msg and "\n" not in msg


def test_a_setting_the_record_predates_takes_its_legacy_value():
    from envs.base import settings_differ
    now = {"image_size": 64, "track_substeps": 40, "data_policy": {"p": 1}}
    # recorded before track_substeps existed: it ran with 0 (Metaworld's own dynamics)
    assert settings_differ({"image_size": 64}, now, ignore=("data_policy",)) == ["track_substeps"]
    assert settings_differ({"image_size": 64}, {**now, "track_substeps": 0},
                           ignore=("data_policy",)) == []
    # a key without a legacy value, or one since removed, is not compared
    assert settings_differ({"image_size": 64, "gone": 1}, {"image_size": 64, "new": 2}) == []
    block = {"image_size": 64, "data_policy": {"p": 1}}
    assert settings_differ({"data_policy": {"p": 2}}, block, ignore=("data_policy",)) == []
    assert settings_differ({"data_policy": {"p": 2}}, block) == ["data_policy.p"]


def test_nested_settings_compare_field_by_field_with_dotted_legacy_values():
    """A nested config (the data policy) is compared field by field; a field added later
    takes its dotted LEGACY_CFG_DEFAULTS value in records that predate it, so a dataset
    collected before ``start_share`` existed still resumes under the same policy."""
    from envs.base import setting_value, settings_differ
    old = {"track_substeps": 40, "data_policy": {"warmup_max": 60}}
    same = {"track_substeps": 40, "data_policy": {"warmup_max": 60, "start_share": 0.0}}
    assert settings_differ(old, same) == []
    share = {"track_substeps": 40, "data_policy": {"warmup_max": 60, "start_share": 0.4}}
    assert settings_differ(old, share) == ["data_policy.start_share"]
    assert settings_differ(old, share, ignore=("data_policy",)) == []
    assert setting_value(old, "data_policy.start_share") == 0.0
    assert setting_value(share, "data_policy.start_share") == 0.4
    assert setting_value(old, "track_substeps") == 40


def test_env_set_makes_a_variant_and_refuses_what_does_not_match(tmp_path, env):
    """``--env-set FIELD=VALUE`` (``elast_cli.common.make_env``): values read as JSON, an
    unknown setting names the ones there are, a variant's data records its settings, and a
    model of the default settings is refused in the variant (and the other way round)."""
    from elast_cli.common import env_settings, make_env
    from elast_cli.planning import PlanSettings
    b = "elast/BlockS-v0"
    assert env_settings(b, ["image_size=32", "max_steps=none"]) == {
        "image_size": 32, "max_steps": None}
    with pytest.raises(CommandError, match="FIELD=VALUE"):
        env_settings(b, ["image_size"])
    with pytest.raises(CommandError, match="no such setting.*image_size"):
        make_env(b, ["nosuch=1"])
    with pytest.raises(CommandError, match="image_size is an integer"):
        env_settings(b, ["image_size=32.5"])
    r = envs.collect("BlockS", tmp_path / "d", episodes=2, horizon=3, progress=False,
                     env_settings={"image_size": 32})
    meta = json.loads((tmp_path / "d" / "meta.json").read_text())
    assert meta["env_cfg"]["image_size"] == 32 and r.episodes == 2
    assert envs.load_dataset(tmp_path / "d", "BlockS").obs.shape[-3:] == (32, 32, 3)
    write_fp(tmp_path / "variant", meta["env_cfg"])
    small = make_env("elast/BlockS-v0", ["image_size=32"])
    try:
        assert small.unwrapped.cfg.image_size == 32
        check_trained_dynamics(tmp_path / "variant", small, "elast/BlockS-v0")
    finally:
        small.close()
    with pytest.raises(CommandError, match="image_size=32"):
        check_trained_dynamics(tmp_path / "variant", env, "elast/BlockS-v0")
    s = PlanSettings("BlockS", n_iter=50, env_set=("image_size=32", "max_steps=9"))
    argv = s.argv()
    assert argv[-4:] == ["--env-set", "image_size=32", "--env-set", "max_steps=9"]
    assert "--env-set" not in PlanSettings("BlockS").argv()
    import argparse

    from elast_cli.planning import add_settings_flags
    p = argparse.ArgumentParser()
    add_settings_flags(p)
    p.add_argument("--planner", default="elast")
    assert PlanSettings.from_args(p.parse_args(argv)) == s  # the flags round-trip


def test_case_log_keys_env_settings_by_value_not_spelling(tmp_path):
    """An evaluation's case log records ``--env-set`` as the settings the environment takes:
    the same settings in another order or spelling resume it, other values do not."""
    from types import SimpleNamespace

    from elast_cli.planning import PlanSettings, _case_log_settings

    def logged(*items):
        s = PlanSettings("BlockS", n_iter=50, env_set=items)
        run = SimpleNamespace(settings=s, planner="elast", model_path=tmp_path,
                              env_id="elast/BlockS-v0", difficulty="medium")
        return _case_log_settings(run, 5, 0)

    a = logged("image_size=32", "max_steps=9")
    assert a["env_set"] == {"image_size": 32, "max_steps": 9}
    assert logged("max_steps=9", "image_size=32") == a
    assert logged("max_steps=9", "image_size=32", "max_steps=10") != a  # the last one holds
    assert logged("max_steps=10", "image_size=32", "max_steps=9") == a
    assert "env_set" not in logged()
