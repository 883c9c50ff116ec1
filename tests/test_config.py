"""Experiment YAML: validation errors name the file and the field, before anything runs."""

from pathlib import Path

import pytest
from helpers import run_uavbs

from uavbs.config import ConfigError, expand_grid, load_experiment

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _write(tmp_path, text, name="exp.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_configs_validate(path):
    exp = load_experiment(path)
    assert expand_grid(exp, str(path))


def test_paper_configs_have_the_paper_shape():
    reward = load_experiment(CONFIGS / "reward.yaml")
    assert reward.trpo.iterations == 4000 and reward.trpo.batch_size == 10000
    assert reward.grid == {"env.reward": ["r1", "r2"], "seed": [0, 1, 2, 3, 4, 5]}
    assert reward.env.radio == "high-rise"
    radio = load_experiment(CONFIGS / "radio.yaml")
    assert radio.grid == {"env.radio": ["high-rise", "suburban"], "seed": [0, 1, 2, 3, 4, 5]}
    assert radio.env.reward == "r1" and radio.trpo.iterations == 4000


def test_grid_is_the_cartesian_product_with_typed_values(tmp_path):
    p = _write(
        tmp_path,
        "name: g\ngrid:\n  env.radio: [urban, suburban]\n  seed: [1, 2, 3]\n  trpo.max_kl: [0.01, 1]\n",
    )
    trials = expand_grid(load_experiment(p), str(p))
    assert len(trials) == 12
    points = [pt for pt, _ in trials]
    assert points[0] == {"env.radio": "urban", "seed": 1, "trpo.max_kl": 0.01}
    assert {cfg.trpo.max_kl for _, cfg in trials} == {0.01, 1.0}
    assert {cfg.seed for _, cfg in trials} == {1, 2, 3}


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("name: x\nenv:\n  raido: urban\n", ["exp.yaml", "env.raido", "did you mean 'radio'"]),
        ("name: x\nenv:\n  radio: rural\n", ["env.radio", "rural"]),
        ("name: x\ntrpo:\n  max_kl: fast\n", ["trpo.max_kl", "fast"]),
        ("name: x\ntrpo:\n  gamma: 1.5\n", ["trpo.gamma", "less than or equal to 1"]),
        ("name: x\nenv:\n  h_min: 300\n", ["env", "h_min"]),
        ("name: x\ngrid:\n  env.radoi: [urban]\n", ["grid.env.radoi", "did you mean 'radio'"]),
        ("name: x\ngrid:\n  seed: []\n", ["grid.seed", "empty"]),
        ("name: x\ngrid:\n  env.reward: [r1, r3]\n", ["env.reward", "r3"]),
        (
            "name: x\nrollout:\n  num_envs_per_worker: 100\ntrpo:\n  batch_size: 50\n",
            ["batch_size"],
        ),
        (
            "name: x\nrollout:\n  num_envs_per_worker: 30\ntrpo:\n  batch_size: 100\n",
            ["multiple of the 30 envs"],
        ),
        ("- just\n- a list\n", ["expected a mapping"]),
        ("name: [unclosed\n", ["not valid YAML"]),
        ("env: {}\n", ["name", "Field required"]),
    ],
)
def test_bad_config_is_one_clear_error(tmp_path, text, needles):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_experiment(p)
    for needle in needles:
        assert needle in str(info.value), str(info.value)


def test_missing_file_and_bad_override(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_experiment(tmp_path / "nope.yaml")
    p = _write(tmp_path, "name: x\n")
    with pytest.raises(ConfigError, match="key=value"):
        load_experiment(p, ["trpo.max_kl"])
    with pytest.raises(ConfigError, match="did you mean 'max_kl'"):
        load_experiment(p, ["trpo.max_k=0.1"])
    assert load_experiment(p, ["trpo.max_kl=0.05", "env.radio=urban"]).trpo.max_kl == 0.05


def test_yaml_is_read_with_a_safe_loader(tmp_path):
    p = _write(tmp_path, "name: !!python/object/apply:os.system ['echo hacked']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_experiment(p)


def test_cli_reports_the_error_without_traceback_and_writes_nothing(tmp_path):
    p = _write(tmp_path, "name: bad\nenv:\n  raido: urban\n")
    storage = tmp_path / "results"
    proc = run_uavbs("train", p, "--storage", storage, timeout=120)
    assert proc.returncode == 2
    assert "env.raido" in proc.stderr and "Traceback" not in proc.stderr
    assert not storage.exists()


def test_set_overrides_a_dotted_grid_axis_and_keeps_the_others(tmp_path):
    radio = CONFIGS / "radio.yaml"
    exp = load_experiment(radio, ["grid.env.radio=[suburban]", "grid.seed=[3, 4]"])
    assert exp.grid == {"env.radio": ["suburban"], "seed": [3, 4]}
    assert [c.env.radio for _, c in expand_grid(exp, str(radio))] == ["suburban"] * 2
    with pytest.raises(
        ConfigError, match=r"grid\.env\.radi: names no field .*did you mean 'radio'"
    ):
        load_experiment(radio, ["grid.env.radi=[suburban]"])
    with pytest.raises(ConfigError, match="radio"):
        load_experiment(radio, ["grid.env.radio=[mars]"])


def test_debug_shows_the_traceback_of_a_refusal(tmp_path, capsys):
    from uavbs.tools.cli import main

    assert main(["report", str(tmp_path / "none")]) == 2
    assert "no such folder" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="no such folder"):
        main(["--debug", "report", str(tmp_path / "none")])


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["evaluate", "x", "--episodes", "0"], "--episodes"),
        (["evaluate", "x", "--placements=-1"], "--placements"),
        (["report", "x", "--smooth", "0"], "--smooth"),
        (["report", "x", "--reference-episodes", "two"], "--reference-episodes"),
        (["bench", "env", "--repeats", "0"], "--repeats"),
        (["oracle", "--samples", "-5"], "--samples"),
    ],
)
def test_a_count_below_its_least_is_refused_by_the_parser_naming_the_flag(argv, flag, capsys):
    from uavbs.tools.cli import main

    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: expected a whole number" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "command", [["report", "x"], ["evaluate", "x"], ["export", "x", "--storage", "s"]]
)
def test_an_output_folder_that_is_a_file_is_refused_before_any_work(command, tmp_path, capsys):
    from uavbs.tools.cli import main

    taken = tmp_path / "taken"
    taken.write_text("kept")
    flag = "--to" if command[0] == "export" else "--out"
    with pytest.raises(SystemExit):
        main([*command, flag, str(taken)])
    assert f"argument {flag}: '{taken}' is a file, not a folder" in capsys.readouterr().err
    assert taken.read_text() == "kept"


def test_a_stored_table_that_is_not_parquet_is_one_error_naming_it(tmp_path, capsys):
    from uavbs.tools.cli import main

    exp = tmp_path / "exp"
    (exp / "metrics").mkdir(parents=True)
    bad = exp / "metrics" / "t000_seed=0-000001-000002.parquet"
    bad.write_bytes(b"overwritten by something else entirely")
    assert main(["report", str(exp), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: report: ") and str(bad) in err and "Traceback" not in err
