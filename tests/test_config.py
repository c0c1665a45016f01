"""Config errors are one line that names the key and what is valid."""

import subprocess
import sys

import pytest

from softac.config import ConfigError, Config, SACConfig, field_docs, load_config, replace, to_dict, from_dict


@pytest.mark.parametrize("override,needle", [
    (["algo.batch_sise=3"], "did you mean 'batch_size'"),
    (["algo.batch_size=abc"], "algo.batch_size: expected int"),
    (["algo.tau=3"], "algo.tau: 3.0 is out of range"),
    (["algo.aggregation=mn"], "expected one of 'min', 'mean', 'median'"),
    (["algo.hidden_sizes=12"], "algo.hidden_sizes: expected a list of int"),
    (["envv.id=x"], "unknown key 'envv': did you mean 'env'"),
    (["algo=sacc"], "algo.name: unknown learner 'sacc'"),
    (["run.total_steps"], "expected key=value"),
    (["algo.compile=maybe"], "expected one of 'auto', 'on', 'off'"),
])
def test_bad_overrides_give_one_line(override, needle):
    with pytest.raises(ConfigError) as e:
        load_config("pendulum", override)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_on_and_off_stay_words():
    """YAML 1.1 reads a bare on / off as a bool; a setting whose values are 'on' / 'off' still gets the word."""
    assert load_config("pendulum", ["algo.compile=on"]).algo.compile == "on"
    assert load_config("pendulum", ["algo.compile=off"]).algo.compile == "off"


def test_unknown_preset_suggests_closest():
    with pytest.raises(ConfigError, match="did you mean 'pendulum'"):
        load_config("pendulm")


def test_overrides_types_and_yaml_round_trip(tmp_path):
    cfg = load_config("pendulum", ["algo.batch_size=512", "algo.hidden_sizes=[64, 64]", "algo.target_entropy=-4",
                                   "env.max_episode_steps=null"])
    assert cfg.algo.batch_size == 512 and cfg.algo.hidden_sizes == (64, 64) and cfg.algo.target_entropy == -4.0
    assert from_dict(to_dict(cfg)) == cfg
    assert replace(cfg, **{"run.seed": 7}).run.seed == 7
    with pytest.raises(Exception):
        cfg.algo.batch_size = 3  # frozen


def test_every_field_is_documented():
    from softac.config import BufferConfig, EnvConfig, RunConfig
    import dataclasses

    for cls in (Config, EnvConfig, SACConfig, BufferConfig, RunConfig):
        docs = field_docs(cls)
        missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
        assert not missing, f"{cls.__name__} fields without a docstring: {missing}"


def test_every_preset_builds():
    from softac.config import preset_paths

    names = list(preset_paths())
    assert {"pendulum", "inverted-double-pendulum", "bipedal-walker", "bipedal-walker-hardcore"} <= set(names)
    for name in names:
        load_config(name)
    r4 = load_config("report004-walker")
    assert (r4.algo.lr_actor, r4.algo.gamma, r4.algo.tau, r4.algo.target_entropy, r4.algo.batch_size,
            r4.algo.hidden_sizes, r4.run.seed) == (3e-4, 0.99, 0.002, -4.0, 512, (512, 512), 42)
    r4h = load_config("report004-hardcore")
    assert (r4h.algo.target_entropy, r4h.algo.batch_size) == (-2.0, 300)


def test_cli_error_is_one_line_without_traceback():
    p = subprocess.run([sys.executable, "-m", "softac.cli", "train", "pendulum", "algo.lr_actor=-1"],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "algo.lr_actor" in p.stderr and "Traceback" not in p.stderr
