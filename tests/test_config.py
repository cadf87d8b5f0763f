"""Loading, overriding and validating task and model configs; every bad input is one located error."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from fittsctl import config
from fittsctl.config import TaskConfig, load_sweep_config, load_task
from fittsctl.errors import ConfigError
from tests.conftest import CONFIGS

MINIMAL = "model: {model}\nstart: {{hand: [0.0, 0.30]}}\ntarget: [0.0, 0.45]\nradius: 0.03\n"


def _task_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "task.yaml"
    path.write_text(text.format(model=CONFIGS / "model.yaml"))
    return path


def test_shipped_reach_config_is_the_paper_task(reach_task: TaskConfig):
    assert reach_task.target == (0.0, 0.45) and reach_task.radius == 0.03
    assert (reach_task.nodes, reach_task.k_u, reach_task.k_t) == (40, 1.0, 100.0)
    assert reach_task.motor_noise_std == 0.036 and reach_task.velocity_accuracy == 0.2
    assert reach_task.initial_covariance == (2e-4, 1e-4, 1e-7, 1e-7)
    assert reach_task.start_joints_rad == pytest.approx((0.4061, 2.1532), abs=1e-4)
    assert reach_task.model.muscles.max_isometric_force == pytest.approx([31.8 * f for f in (18, 14, 22, 12, 5, 10)])


def test_shipped_model_matches_the_published_parameters(reach_task: TaskConfig):
    published = yaml.safe_load((Path(__file__).parent / "data" / "model_parameters.yaml").read_text())
    published.pop("noise")
    assert reach_task.model.model_dump(mode="json", exclude={"description", "kind"}) == {
        key: value for key, value in published.items() if key != "description"
    }


def test_resolved_config_reproduces_the_task(tmp_path: Path, reach_task: TaskConfig):
    resolved = tmp_path / "config.yaml"
    resolved.write_text(reach_task.to_yaml())
    assert load_task(resolved) == reach_task


def test_dotted_overrides_reach_nested_keys_and_the_model(tmp_path: Path):
    task = load_task(
        _task_file(tmp_path, MINIMAL),
        overrides=["solver.max_iter=500", "radius=0.035", "model.skeleton.m1=1.5", "solver.ipopt.mu_strategy=adaptive"],
    )
    assert task.solver.max_iter == 500 and task.radius == 0.035
    assert task.model.skeleton.m1 == 1.5 and task.solver.ipopt == {"mu_strategy": "adaptive"}
    assert task.name == "task" and task.nodes == 40


def test_model_option_replaces_the_task_model(tmp_path: Path):
    model = yaml.safe_load((CONFIGS / "model.yaml").read_text())
    model["skeleton"]["l2"] = 0.35
    other = tmp_path / "longer-forearm.yaml"
    other.write_text(yaml.safe_dump(model))
    assert load_task(_task_file(tmp_path, MINIMAL), model_path=other).model.skeleton.l2 == 0.35


def test_joint_start(tmp_path: Path):
    text = MINIMAL.replace("{{hand: [0.0, 0.30]}}", "{{joints: [0.5, 2.0]}}")
    assert load_task(_task_file(tmp_path, text)).start_joints_rad == (0.5, 2.0)


BAD_TASKS = {
    "unknown key": (MINIMAL + "nodez: 40\n", "task.yaml:5: nodez: unknown key"),
    "wrong type": (MINIMAL.replace("0.03", "wide"), "task.yaml:4: radius: 'wide': Input should be a valid number"),
    "negative radius": (MINIMAL.replace("0.03", "-0.01"), "task.yaml:4: radius: -0.01: Input should be greater than 0"),
    "zero radius": (MINIMAL.replace("0.03", "0"), "radius: 0: Input should be greater than 0"),
    "missing key": (MINIMAL.replace("radius: 0.03\n", ""), "task.yaml: radius: required key is missing"),
    "out of reach": (MINIMAL.replace("[0.0, 0.45]", "[0.0, 0.70]"), "task.yaml:3: target: out of the arm's reach"),
    "start out of range": (
        MINIMAL.replace("{{hand: [0.0, 0.30]}}", "{{joints: [-0.2, 2.0]}}"),
        "task.yaml:2: start.joints: [-0.2, 2.0] is outside the joint range: shoulder (0, 3.142), elbow (0, 3.142) rad",
    ),
    "start hand needs negative shoulder": (
        MINIMAL.replace("[0.0, 0.30]", "[0.3, 0.05]"), "task.yaml:2: start.hand: (0.3, 0.05) m needs a shoulder angle"
    ),
    "two starts": (
        MINIMAL.replace("{{hand: [0.0, 0.30]}}", "{{hand: [0.0, 0.30], joints: [0.4, 2.1]}}"),
        "task.yaml:2: start: give exactly one of",
    ),
    "malformed yaml": (MINIMAL.replace("[0.0, 0.45]", "[0.0, 0.45"), "task.yaml:4: malformed YAML"),
    "not a mapping": ("- 1\n- 2\n", "task.yaml: must be a YAML mapping"),
    "missing model file": (MINIMAL.replace("{model}", "nowhere.yaml"), "task.yaml:1: model: "),
    "unknown linear solver": (MINIMAL + "solver: {{linear_solver: superlu}}\n", "task.yaml:5: solver.linear_solver: 'superlu'"),
    "too few nodes": (MINIMAL + "nodes: 1\n", "task.yaml:5: nodes: 1: Input should be greater than or equal to 2"),
    "unknown linearization": (MINIMAL + "noise_linearization: mean\n", "task.yaml:5: noise_linearization: 'mean'"),
}


@pytest.mark.parametrize("text, expected", BAD_TASKS.values(), ids=BAD_TASKS.keys())
def test_bad_task_is_one_located_error(tmp_path: Path, text: str, expected: str):
    with pytest.raises(ConfigError) as raised:
        load_task(_task_file(tmp_path, text))
    message = str(raised.value)
    assert expected in message and "\n" not in message


def test_missing_task_file(tmp_path: Path):
    with pytest.raises(ConfigError, match="nothing.yaml: file not found"):
        load_task(tmp_path / "nothing.yaml")


def test_bad_model_value_names_the_model_file_and_line(tmp_path: Path):
    model = (CONFIGS / "model.yaml").read_text().replace("m2: 1.0", "m2: -1.0")
    (tmp_path / "model.yaml").write_text(model)
    line = next(i for i, text in enumerate(model.splitlines(), 1) if "m2: -1.0" in text)
    (tmp_path / "task.yaml").write_text(MINIMAL.format(model="model.yaml"))
    with pytest.raises(ConfigError, match=rf"model.yaml:{line}: skeleton.m2: -1.0: Input should be greater than 0"):
        load_task(tmp_path / "task.yaml")


@pytest.mark.parametrize(
    "override, expected",
    [
        ("solver.max_itr=3", "--set: solver.max_itr: unknown key (did you mean solver.max_iter?)"),
        ("radius", "--set: 'radius' is not KEY=VALUE"),
        ("radius=-1", "--set: radius: -1: Input should be greater than 0"),
        ("target=[0, 0.9]", "--set: target: out of the arm's reach"),
        ("start.hand.x=1", "--set: start.hand.x: unknown key"),
        ("model.skeleton.m9=1", "--set: model.skeleton.m9: unknown key (did you mean model.skeleton.m2?)"),
    ],
)
def test_bad_override_is_one_error(tmp_path: Path, override: str, expected: str):
    with pytest.raises(ConfigError) as raised:
        load_task(_task_file(tmp_path, MINIMAL), overrides=[override])
    assert expected in str(raised.value)


def test_pi_bounds_are_exclusive_for_start_joints(tmp_path: Path):
    text = MINIMAL.replace("{{hand: [0.0, 0.30]}}", f"{{{{joints: [0.5, {math.pi}]}}}}")
    with pytest.raises(ConfigError, match="outside the joint range"):
        load_task(_task_file(tmp_path, text))


# --- reading YAML: bytes, text, one parse, duplicate keys, limits -----------------------------


def _task_with(tmp_path: Path, extra: str) -> Path:
    """MINIMAL's task file with the YAML text ``extra`` after it (taken as it is, braces and all)."""
    path = _task_file(tmp_path, MINIMAL)
    path.write_text(path.read_text() + extra)
    return path


def _line_of(text: str, start: str, occurrence: int = 1) -> int:
    """The line number of the ``occurrence``-th line of ``text`` that starts with ``start``."""
    return [number for number, line in enumerate(text.splitlines(), 1) if line.startswith(start)][occurrence - 1]


def _one_error(path: Path, **options) -> str:
    """The message of the ConfigError that loading the task ``path`` raises, checked to be one line."""
    with pytest.raises(ConfigError) as raised:
        load_task(path, **options)
    message = str(raised.value)
    assert len(message.splitlines()) == 1, message
    return message


def _sweep_error(path: Path) -> str:
    with pytest.raises(ConfigError) as raised:
        load_sweep_config(path)
    message = str(raised.value)
    assert len(message.splitlines()) == 1, message
    return message


def _quick_sweep_text(**changes) -> str:
    data = yaml.safe_load((CONFIGS / "fitts-quick.yaml").read_text())
    data.update(model=str(CONFIGS / "model.yaml"), **changes)
    return yaml.safe_dump(data, sort_keys=False)


@pytest.mark.parametrize(
    "extra, expected",
    [
        ("nodes: 30\nk_u: 2.0\nnodes: 20\n", "task.yaml:7: duplicate key 'nodes' (first at line 5)"),
        ("solver:\n  tol: 1.0e-3\n  max_iter: 10\n  tol: 1.0e-4\n", "task.yaml:8: duplicate key 'tol' (first at line 6)"),
        ("solver: {ipopt: {mu_init: 0.1, mu_init: 0.2}}\n", "task.yaml:5: duplicate key 'mu_init' (first at line 5)"),
        ("1: a\n1.0: b\n", "task.yaml:6: duplicate key 1.0 (first at line 5)"),  # equal keys, one dict entry
    ],
)
def test_a_duplicate_key_at_any_depth_is_an_error(tmp_path: Path, extra: str, expected: str):
    assert expected in _one_error(_task_with(tmp_path, extra))


def test_a_duplicate_key_in_the_model_file_names_that_file(tmp_path: Path):
    model = (CONFIGS / "model.yaml").read_text()
    line = next(i for i, text in enumerate(model.splitlines(), 1) if text.strip().startswith("lc2:"))
    (tmp_path / "model.yaml").write_text(model.replace("  lc2:", "  l1: 0.31\n  lc2:", 1))
    (tmp_path / "task.yaml").write_text(MINIMAL.format(model="model.yaml"))
    message = _one_error(tmp_path / "task.yaml")
    first = next(i for i, text in enumerate(model.splitlines(), 1) if text.strip().startswith("l1:"))
    assert f"model.yaml:{line}: duplicate key 'l1' (first at line {first})" in message


def test_a_duplicate_key_in_a_sweep_file(tmp_path: Path):
    path = tmp_path / "sweep.yaml"
    path.write_text(_quick_sweep_text() + "modes: [mpc]\n")
    text = path.read_text()
    expected = f"sweep.yaml:{_line_of(text, 'modes:', 2)}: duplicate key 'modes' (first at line {_line_of(text, 'modes:')})"
    assert expected in _sweep_error(path)


def test_a_merged_key_that_the_mapping_sets_again_is_no_duplicate(tmp_path: Path):
    path = _task_with(tmp_path, "solver:\n  <<: {max_iter: 100, tol: 1.0e-2}\n  tol: 1.0e-3\n")
    assert (load_task(path).solver.tol, load_task(path).solver.max_iter) == (1e-3, 100)
    path = _task_with(tmp_path, "spare: &fast {max_iter: 100, tol: 1.0e-2}\nsolver: {<<: *fast, tol: 1.0e-3}\n")
    assert "task.yaml:5: spare: unknown key" in _one_error(path)  # the anchor's own key is the one problem


def test_the_file_is_parsed_once_by_the_config_loader(tmp_path: Path, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("a second parse of the file")

    for name in ("compose", "safe_load", "load"):
        monkeypatch.setattr(yaml, name, refuse)
    composed = []
    original = config._ConfigLoader.get_single_node
    monkeypatch.setattr(config._ConfigLoader, "get_single_node", lambda loader: composed.append(1) or original(loader))
    load_task(_task_file(tmp_path, MINIMAL))
    assert len(composed) == 2  # the task file and the model file, once each


def test_a_file_over_the_size_limit_is_refused_before_parsing(tmp_path: Path):
    path = _task_file(tmp_path, MINIMAL + "# " + "x" * config.MAX_CONFIG_BYTES + "\n")
    size = path.stat().st_size
    assert f"task.yaml: file is {size} bytes, more than the limit of {config.MAX_CONFIG_BYTES} bytes" in _one_error(path)


def test_a_file_at_the_size_limit_is_read(tmp_path: Path):
    text = MINIMAL.format(model=CONFIGS / "model.yaml")
    path = tmp_path / "task.yaml"
    path.write_text(text + "#" * (config.MAX_CONFIG_BYTES - len(text.encode()) - 1) + "\n")
    assert path.stat().st_size == config.MAX_CONFIG_BYTES and load_task(path).radius == 0.03


@pytest.mark.parametrize(
    "raw, expected",
    [
        (b"radius: 0.03\nname: caf\xe9\n", "task.yaml:2: not UTF-8 text (byte 22)"),  # Latin-1
        (b"\x89PNG\r\n\x1a\n\x00\x00", "task.yaml:1: not UTF-8 text (byte 0)"),
        (b"\xef\xbb\xbfradius: 0.03\n\xc3", "task.yaml:2: not UTF-8 text (byte 16)"),  # the offset counts the BOM
        (b"a: 1\nb: [\x00]\n", "task.yaml:2: malformed YAML: unacceptable character #x0000"),
        (b"a: 1\n\nb: \x07\n", "task.yaml:3: malformed YAML: unacceptable character #x0007"),
        (b"a: 1\r\nb: 2\r\n\x1b[31m\r\n", "task.yaml:3: malformed YAML: unacceptable character #x001b"),
    ],
)
def test_bytes_that_are_not_yaml_text_are_one_located_error(tmp_path: Path, raw: bytes, expected: str):
    path = tmp_path / "task.yaml"
    path.write_bytes(raw)
    assert expected in _one_error(path)


def test_a_utf8_byte_order_mark_is_allowed(tmp_path: Path):
    path = _task_with(tmp_path, "# the reach of the paper, with a non-ASCII comment: 15 cm, café\n")
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert load_task(path).radius == 0.03


@pytest.mark.parametrize(
    "extra, expected",
    [
        ("--- 2\n", "task.yaml:5: malformed YAML: expected a single document in the stream (line 1): but found another document"),
        ("solver:\n\t tol: 1\n", "task.yaml:6: malformed YAML: while scanning for the next token: found character '\\t'"),
        ("k_u: *effort\n", "task.yaml:5: malformed YAML: found undefined alias 'effort'"),
        ("k_u: !!int 1.5\n", "task.yaml:5: malformed YAML: '1.5' is not a valid !!int (ValueError"),
        ("k_u: !!float _\n", "task.yaml:5: malformed YAML: '_' is not a valid !!float (IndexError"),
        ("when: 2024-02-30\n", "task.yaml:5: malformed YAML: '2024-02-30' is not a valid !!timestamp (ValueError"),
        ("when: !!timestamp soon\n", "task.yaml:5: malformed YAML: 'soon' is not a valid !!timestamp"),
        ("flag: !!bool maybe\n", "task.yaml:5: malformed YAML: 'maybe' is not a valid !!bool (KeyError"),
        ("k_t: " + "9" * 5000 + "\n", "task.yaml:5: malformed YAML: '999"),
        ("? [a, b]\n: 1\n", "task.yaml:5: malformed YAML: while constructing a mapping (line 1): found unhashable key"),
        ("obj: !!python/object:os.system {}\n", "task.yaml:5: malformed YAML: could not determine a constructor"),
        ("a: 'quoted\n", "task.yaml:6: malformed YAML: while scanning a quoted scalar (line 5): found unexpected end of stream"),
    ],
)
def test_any_yaml_error_is_one_located_line(tmp_path: Path, extra: str, expected: str):
    assert expected in _one_error(_task_with(tmp_path, extra))


@pytest.mark.parametrize(
    "extra, expected",
    [
        ("deep: " + "[" * 40 + "]" * 40 + "\n", f"task.yaml:5: nested more than {config.MAX_NESTING_DEPTH} levels deep"),
        ("loop: &loop [*loop]\n", "nested more than 32 levels deep (through aliases)"),
        ("a: &a [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]\n" + "".join(
            f"{name}: &{name} [{', '.join([f'*{previous}'] * 10)}]\n" for previous, name in zip("abcdef", "bcdefg")
        ), f"more than {config.MAX_CONFIG_ENTRIES} keys and list items"),
    ],
)
def test_documents_that_nest_or_expand_without_bound_are_refused(tmp_path: Path, extra: str, expected: str):
    assert expected in _one_error(_task_with(tmp_path, extra))


def test_unprintable_keys_and_paths_keep_the_message_on_one_line(tmp_path: Path):
    assert "'line\\nbreak': unknown key" in _one_error(_task_with(tmp_path, '"line\\nbreak": 1\n'))
    path = _task_file(tmp_path, MINIMAL.replace("{model}", '"no\\u2028where.yaml"'))
    assert "model: " in _one_error(path) and "file not found" in _one_error(path)
    assert "'a\\nb': unknown key" in _one_error(_task_file(tmp_path, MINIMAL), overrides=["a\nb=1"])


def test_the_model_key_naming_a_folder(tmp_path: Path):
    (tmp_path / "arms").mkdir()
    message = _one_error(_task_file(tmp_path, MINIMAL.replace("{model}", "arms")))
    assert f"task.yaml:1: model: {tmp_path / 'arms'} is a folder, not a model file" in message
    assert f"{tmp_path}: is a folder, not a model file" in _one_error(_task_file(tmp_path, MINIMAL), model_path=tmp_path)
    assert f"{tmp_path}: is a folder, not a config file" in _one_error(tmp_path)


def test_an_unreadable_model_file_says_why(tmp_path: Path, monkeypatch):
    (tmp_path / "model.yaml").write_text((CONFIGS / "model.yaml").read_text())
    (tmp_path / "task.yaml").write_text(MINIMAL.format(model="model.yaml"))
    original = Path.open

    def denied(path, *args, **kwargs):
        if path.name == "model.yaml":
            raise PermissionError(13, "Permission denied", str(path))
        return original(path, *args, **kwargs)

    monkeypatch.setattr(Path, "open", denied)
    assert f"{tmp_path / 'model.yaml'}: cannot read: Permission denied" in _one_error(tmp_path / "task.yaml")


# --- integer bounds and names ----------------------------------------------------------------


@pytest.mark.parametrize(
    "override, expected",
    [
        (f"mpc.seed={2**63}", f"--set: mpc.seed: {2**63}: Input should be less than or equal to {2**63 - 1}"),
        (f"mpc.seed={2**64 + 5}", "--set: mpc.seed:"),
        (f"mpc.max_replans={2**70}", "--set: mpc.max_replans:"),
        (f"solver.max_iter={2**31}", f"--set: solver.max_iter: {2**31}: Input should be less than or equal to {2**31 - 1}"),
    ],
)
def test_integers_beyond_what_hdf5_and_ipopt_hold_are_refused(tmp_path: Path, override: str, expected: str):
    assert expected in _one_error(_task_file(tmp_path, MINIMAL), overrides=[override])


def test_the_largest_storable_seed_and_repeat_are_accepted(tmp_path: Path):
    task = load_task(_task_file(tmp_path, MINIMAL), overrides=[f"mpc.seed={2**63 - 1}", f"mpc.first_repeat={2**63 - 3}", "mpc.repeats=3"])
    assert task.mpc.seed == 2**63 - 1
    message = _one_error(_task_with(tmp_path, f"mpc: {{first_repeat: {2**63 - 3}, repeats: 4}}\n"))
    assert "task.yaml:5: mpc: the last repeat, first_repeat + repeats - 1, is more than" in message


def test_a_sweep_seed_has_the_same_bound(tmp_path: Path):
    path = tmp_path / "sweep.yaml"
    path.write_text(_quick_sweep_text(mpc={"seed": 2**63}))
    line = _line_of(path.read_text(), "  seed:")
    assert f"sweep.yaml:{line}: mpc.seed: 9223372036854775808: Input should be less than or equal to" in _sweep_error(path)


@pytest.mark.parametrize(
    "target",
    ["[1.0e+200, 0.45]", "[0.0, -1.0e+300]", "[1.0e-200, 1.0e-200]"],
)
def test_extreme_coordinates_are_a_config_error(tmp_path: Path, target: str):
    message = _one_error(_task_file(tmp_path, MINIMAL.replace("[0.0, 0.45]", target)))
    assert "task.yaml:3: target: out of the arm's reach" in message


def test_extreme_segment_lengths_are_a_config_error(tmp_path: Path):
    message = _one_error(_task_file(tmp_path, MINIMAL), overrides=["model.skeleton.l1=1.0e-200", "model.skeleton.l2=1.0e-200"])
    assert "start.hand: [0.0, 0.3] m for segments of 1e-200 and 1e-200 m is beyond floating point" in message


@pytest.mark.parametrize("name", ["../../escape", "/abs/path", ".", "..", ".hidden", "a b", "a/b", "x+y", "", "é", "n" * 101])
def test_a_sweep_name_must_be_a_plain_name(tmp_path: Path, name: str):
    path = tmp_path / "sweep.yaml"
    path.write_text(_quick_sweep_text(name=name))
    message = _sweep_error(path)
    assert "name: " in message and "is not a plain name (the default output folder is runs/<name>)" in message


@pytest.mark.parametrize("name", ["fitts-2", "A.b_c-d", "0", "n" * 100])
def test_plain_sweep_names(tmp_path: Path, name: str):
    path = tmp_path / "sweep.yaml"
    path.write_text(_quick_sweep_text(name=name))
    assert load_sweep_config(path).name == name


def test_a_sweep_named_by_an_unplain_file_name_says_how_to_fix_it(tmp_path: Path):
    path = tmp_path / "my sweep.yaml"
    path.write_text(_quick_sweep_text().replace("name: fitts-quick\n", ""))
    assert "'my sweep' is not a plain name" in _sweep_error(path) and "set 'name:' in the file" in _sweep_error(path)


@pytest.mark.parametrize(
    "name, accepted",
    [("plan-0001-target_0_0.35-radius_0.031", True), ("mpc-0003-k_t_1e+02", True), ("t" * 200, True),
     ("t" * 201, False), ("../x", False), ("-lead", False), ("two words", False)],
)
def test_a_task_name_is_a_trial_id_like_name(tmp_path: Path, name: str, accepted: bool):
    path = _task_with(tmp_path, f"name: '{name}'\n")
    if accepted:
        assert load_task(path).name == name
    else:
        assert "task.yaml:5: name: " in _one_error(path) and "is not a plain name" in _one_error(path)


def test_an_ipopt_number_in_exponent_form_without_a_point_is_a_number_not_yaml_11s_string():
    task = load_task(CONFIGS / "reach.yaml", overrides=["solver.ipopt.mu_init=1e-4", "solver.ipopt.mu_strategy=adaptive"])
    assert task.solver.ipopt == {"mu_init": 1e-4, "mu_strategy": "adaptive"}
    assert isinstance(task.solver.ipopt["mu_init"], float)


@pytest.mark.parametrize("option", ["output_file", "option_file_name"])
def test_ipopt_may_not_read_or_write_files_of_its_own(option: str):
    with pytest.raises(ConfigError, match=rf"--set: solver.ipopt.{option}: IPOPT may not read or write files"):
        load_task(CONFIGS / "reach.yaml", overrides=[f"solver.ipopt.{option}=../../elsewhere.txt"])


def test_text_that_cannot_be_stored_is_refused_at_load(tmp_path: Path):
    model = yaml.safe_load((CONFIGS / "model.yaml").read_text())
    model["muscles"]["names"][2] = "deltoid\0anterior"
    (tmp_path / "model.yaml").write_text(yaml.safe_dump(model))
    task = yaml.safe_load((CONFIGS / "reach.yaml").read_text())
    task["model"] = "model.yaml"
    (tmp_path / "task.yaml").write_text(yaml.safe_dump(task))
    with pytest.raises(ConfigError, match=r"model.yaml:\d+: muscles.names.2: text with a NUL character cannot be stored"):
        load_task(tmp_path / "task.yaml")
    with pytest.raises(ConfigError, match="--set: model.description: text that is not valid Unicode"):
        load_task(CONFIGS / "reach.yaml", overrides=['model.description="\\ud800"'])


# --- TaskConfig.with_changes: the notebook's --set -----------------------------------------------

CHANGES = {
    "radius": 0.02,
    "target": [0.1, 0.5],
    "solver.max_iter": 500,
    "solver.ipopt.mu_strategy": "adaptive",
    "mpc.repeats": 2,
    "model.skeleton.m2": 1.1,
}


def test_with_changes_gives_the_config_the_yaml_file_and_set_give(tmp_path: Path):
    base = load_task(_task_file(tmp_path, MINIMAL))
    model = yaml.safe_load((CONFIGS / "model.yaml").read_text())
    model["skeleton"]["m2"] = 1.1
    changed_dir = tmp_path / "changed"
    changed_dir.mkdir()
    (changed_dir / "model.yaml").write_text(yaml.safe_dump(model))
    (changed_dir / "task.yaml").write_text(
        "model: model.yaml\nstart: {hand: [0.0, 0.30]}\ntarget: [0.1, 0.5]\nradius: 0.02\n"
        "solver: {max_iter: 500, ipopt: {mu_strategy: adaptive}}\nmpc: {repeats: 2}\n"
    )
    from_yaml = load_task(changed_dir / "task.yaml")
    from_set = load_task(_task_file(tmp_path, MINIMAL), overrides=[f"{key}={value}" for key, value in CHANGES.items()])
    changed = base.with_changes(**CHANGES)
    assert changed == from_yaml == from_set
    assert (changed.radius, changed.target, changed.model.skeleton.m2) == (0.02, (0.1, 0.5), 1.1)
    assert base.radius == 0.03 and base.model.skeleton.m2 == 1.0 and base.solver.max_iter == 3000


def test_with_changes_takes_numpy_values_as_the_numbers_and_lists_they_hold(reach_task: TaskConfig):
    changed = reach_task.with_changes(target=np.array([0.1, 0.5]), radius=np.float64(0.02), **{"mpc.seed": np.int64(4)})
    assert changed == reach_task.with_changes(target=[0.1, 0.5], radius=0.02, **{"mpc.seed": 4})
    assert type(changed.mpc.seed) is int
    assert TaskConfig.model_validate(yaml.safe_load(changed.to_yaml())) == changed


def test_with_changes_of_the_start_replaces_the_choice_of_hand_or_joints(reach_task: TaskConfig):
    changed = reach_task.with_changes(solver={"max_iter": 7}, start={"joints": [0.5, 2.0]})
    assert changed.solver.max_iter == 7 and changed.solver.tol == reach_task.solver.tol
    assert changed.start_joints_rad == (0.5, 2.0) and changed.start.hand is None


@pytest.mark.parametrize(
    "key, value, set_text",
    [
        ("radius", -1, "radius=-1"),
        ("radius", "wide", "radius=wide"),
        ("solver.max_itr", 3, "solver.max_itr=3"),
        ("start.hand.x", 1, "start.hand.x=1"),
        ("model.skeleton.m9", 1, "model.skeleton.m9=1"),
        ("mpc.repeats", 0, "mpc.repeats=0"),
        ("nodes", 1, "nodes=1"),
        ("target", [0, 0.9], "target=[0, 0.9]"),
        ("solver.linear_solver", "superlu", "solver.linear_solver=superlu"),
        ("solver.ipopt.output_file", "log.txt", "solver.ipopt.output_file=log.txt"),
        ("name", "two words", "name=two words"),
        ("name", "a\0b", 'name="a\\0b"'),
        ("model.skeleton.joint_friction", [[0.05, 0.025]], "model.skeleton.joint_friction=[[0.05, 0.025]]"),
    ],
)
def test_a_bad_change_is_the_error_set_gives(tmp_path: Path, key: str, value, set_text: str):
    path = _task_file(tmp_path, MINIMAL)
    with pytest.raises(ConfigError) as by_set:
        load_task(path, overrides=[set_text])
    with pytest.raises(ConfigError) as by_change:
        load_task(path).with_changes(**{key: value})
    error = by_change.value
    assert (error.source, error.key, error.message) == ("with_changes", by_set.value.key, by_set.value.message)
    assert str(error) == str(by_set.value).replace("--set", "with_changes", 1)
    assert error.key.startswith(key) and "\n" not in str(error)


def test_a_bad_value_is_named_in_the_error(reach_task: TaskConfig):
    with pytest.raises(ConfigError, match=r"^with_changes: solver.max_iter: -5: Input should be greater than 0$"):
        reach_task.with_changes(**{"solver.max_iter": -5})


def test_a_change_that_breaks_another_key_names_that_key(reach_task: TaskConfig):
    with pytest.raises(ConfigError, match=r"^with_changes: target: out of the arm's reach") as raised:
        reach_task.with_changes(**{"model.skeleton.l1": 0.2, "model.skeleton.l2": 0.15})
    assert raised.value.key == "target"


def test_load_task_needs_only_the_path():
    import fittsctl

    task = fittsctl.load_task(str(CONFIGS / "reach.yaml"))
    assert task == load_task(CONFIGS / "reach.yaml") and task.name == "reach"


def test_with_changes_merges_a_mapping_into_its_section(reach_task):
    tuned = reach_task.with_changes(**{"mpc.seed": 7, "mpc.replan_interval": 0.05})
    merged = tuned.with_changes(mpc={"repeats": 2})
    assert (merged.mpc.seed, merged.mpc.replan_interval, merged.mpc.repeats) == (7, 0.05, 2)
    assert merged.with_changes(solver={"ipopt": {"tol": 1e-6}}).solver.ipopt == {"tol": 1e-6}
    with pytest.raises(ConfigError, match=r"mpc.repeatz: unknown key \(did you mean mpc.repeats\?\)"):
        tuned.with_changes(mpc={"repeatz": 2})


# --- sensing and the MPC estimator (issue 16) ----------------------------------------------------


@pytest.mark.parametrize(
    "extra, expected",
    [
        ("sensing: {position_std: -1.0e-4}\n", "task.yaml:5: sensing.position_std: -0.0001: Input should be greater than or equal to 0"),
        ("sensing: {velocity_std: -0.01}\n", "task.yaml:5: sensing.velocity_std: -0.01: Input should be greater than or equal to 0"),
        ("sensing: {delay_s: -0.05}\n", "task.yaml:5: sensing.delay_s: -0.05: Input should be greater than or equal to 0"),
        ("sensing: null\n", "task.yaml:5: sensing: None: Input should be a valid dictionary"),
        ("mpc: {estimator: ekf}\nsensing: {delay_s: 0.15}\n",
         "sensing.delay_s: 0.15: the sensory delay is longer than the replan interval (mpc.replan_interval = 0.1 s)"),
        ("mpc: {estimator: ekf, replan_interval: 0.05}\nsensing: {delay_s: 0.08}\n",
         "sensing.delay_s: 0.08: the sensory delay is longer than the replan interval (mpc.replan_interval = 0.05 s)"),
        ("mpc: {replan_covariance: estimate}\n", "task.yaml:5: mpc.replan_covariance: estimate: the replans' P_0 from the estimator needs mpc.estimator ekf"),
        ("mpc: {estimator: kalman}\n", "task.yaml:5: mpc.estimator: 'kalman'"),
    ],
)
def test_bad_sensing_and_estimator_settings_are_one_located_error(tmp_path: Path, extra: str, expected: str):
    assert expected in _one_error(_task_with(tmp_path, extra))


def test_a_delay_up_to_the_replan_interval_is_accepted_and_true_state_mpc_takes_any_delay(tmp_path: Path):
    path = _task_file(tmp_path, MINIMAL)
    task = load_task(path, overrides=["mpc.estimator=ekf", "sensing.delay_s=0.1", "mpc.replan_covariance=estimate"])
    assert task.sensing.delay_s == task.mpc.replan_interval == 0.1
    assert load_task(path, overrides=["sensing.delay_s=0.5"]).mpc.estimator == "true-state"
    defaults = load_task(path).sensing
    assert (defaults.position_std, defaults.velocity_std, defaults.delay_s) == (3e-4, 2.4e-3, 0.0)


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (["sensing.position_std=-1"], "--set: sensing.position_std: -1: Input should be greater than or equal to 0"),
        (["sensing.velocity_std=-0.5"], "--set: sensing.velocity_std: -0.5: Input should be greater than or equal to 0"),
        (["sensing.delay_s=-0.01"], "--set: sensing.delay_s: -0.01: Input should be greater than or equal to 0"),
        (["sensing=null"], "--set: sensing: None: Input should be a valid dictionary"),
        (["mpc.estimator=ekf", "sensing.delay_s=0.2"], "--set: sensing.delay_s: 0.2: the sensory delay is longer than the replan interval"),
        (["mpc.replan_covariance=estimate"], "--set: mpc.replan_covariance: estimate: the replans' P_0 from the estimator needs"),
    ],
)
def test_bad_sensing_settings_on_the_command_line_exit_2_with_one_line(tmp_path: Path, overrides: list[str], expected: str):
    from typer.testing import CliRunner

    from fittsctl.cli import app

    arguments = ["mpc", str(CONFIGS / "reach.yaml"), "--out", str(tmp_path / "run")]
    for override in overrides:
        arguments += ["--set", override]
    result = CliRunner().invoke(app, arguments)
    assert result.exit_code == 2, result.output
    assert expected in result.stderr and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "Traceback" not in result.output and not (tmp_path / "run").exists()


def test_the_old_name_of_the_paper_code_linearization_is_read_with_one_notice(caplog):
    from fittsctl import config

    config._noted_renames.clear()
    with caplog.at_level("WARNING", logger="fittsctl"):
        first = load_task(CONFIGS / "reach.yaml", overrides=["noise_linearization=seed"])
        second = load_task(CONFIGS / "reach.yaml", overrides=["noise_linearization=seed"])
    assert first.noise_linearization == second.noise_linearization == "paper-code"
    notices = [record.getMessage() for record in caplog.records if "deprecated" in record.getMessage()]
    assert notices == ["note: noise_linearization: seed is deprecated; use paper-code"]
    assert load_task(CONFIGS / "reach.yaml", overrides=["noise_linearization=paper-code"]).noise_linearization == "paper-code"


@pytest.mark.parametrize(
    "override, expected",
    [
        ("k_t=yes", "--set: k_t: true is a boolean (YAML reads true, yes and on as one"),
        ("nodes=on", "--set: nodes: true is a boolean (YAML reads true, yes and on as one"),
        ("initial_covariance=[1e-4, false, 0, 0]", "--set: initial_covariance.1: false is a boolean (YAML reads true, yes and on as one"),
        ("model.skeleton.m2=true", "--set: model.skeleton.m2: true is a boolean (YAML reads true, yes and on as one"),
        ("solver.ipopt={\"mu_strategy\": true}", "--set: solver.ipopt.mu_strategy: true is a boolean; IPOPT takes a number or a string"),
    ],
)
def test_a_boolean_is_no_number(tmp_path: Path, override: str, expected: str):
    with pytest.raises(ConfigError) as raised:
        load_task(_task_file(tmp_path, MINIMAL), overrides=[override])
    assert expected in str(raised.value)


@pytest.mark.parametrize("name", ["../x", "Mu_strategy", "mu-strategy", "mu strategy", "_tol", "tol_", "mu__init", ""])
def test_an_ipopt_option_name_that_no_ipopt_option_has_is_refused(tmp_path: Path, name: str):
    text = MINIMAL + f"solver:\n  ipopt:\n    {yaml.safe_dump(name).splitlines()[0]}: 1\n"
    with pytest.raises(ConfigError, match=r"task.yaml:\d+: solver.ipopt.*is not an IPOPT option name"):
        load_task(_task_file(tmp_path, text))
    assert load_task(_task_file(tmp_path, MINIMAL + "solver:\n  ipopt:\n    ma57_pivot_order: 2\n")).solver.ipopt == {"ma57_pivot_order": 2}


@pytest.mark.parametrize("key", ["solver..tol", ".radius", "radius.", "solver. .tol"])
def test_an_override_key_with_an_empty_part_is_refused(tmp_path: Path, key: str):
    with pytest.raises(ConfigError, match=r"^--set: .* a key has an empty part"):
        load_task(_task_file(tmp_path, MINIMAL), overrides=[f"{key}=1"])


@pytest.mark.parametrize(
    "start, target, radius",
    [("{hand: [0.0, 0.30]}", "[0.0, 0.30]", 0.03), ("{hand: [0.0, 0.30]}", "[0.02, 0.32]", 0.03),
     ("{hand: [0.1, 0.35]}", "[0.1, 0.37]", 0.03), ("{joints: [0.4061, 2.1532]}", "[0.0, 0.309]", 0.01)],
)
def test_a_target_within_the_radius_of_the_start_is_refused(tmp_path: Path, start: str, target: str, radius: float):
    text = f"model: {{model}}\nstart: {start.replace('{', '{{').replace('}', '}}')}\ntarget: {target}\nradius: {radius}\n"
    with pytest.raises(ConfigError, match=r"task.yaml:3: target: .* within the radius .* the distance must exceed the radius"):
        load_task(_task_file(tmp_path, text))
    if target != "[0.0, 0.30]":  # a smaller target at the same place is a reach
        assert load_task(_task_file(tmp_path, text), overrides=["radius=0.005"]).radius == 0.005


BAD_MODELS = {
    "unknown kind": (("arm26", "kind: arm4\n"), "model.yaml:1: kind: 'arm4' is no built-in model (did you mean arm3?)"),
    "a list shorter than the muscles": (
        ("max_isometric_force: [572.4, 445.2, 699.6, 381.6, 159.0, 318.0]", "max_isometric_force: [572.4, 445.2, 699.6]"),
        "muscles.max_isometric_force: 3 entries for the 6 muscles of muscles.names",
    ),
    "a moment-arm row missing": (("    - [0.0, 0.0, 0.01, 0.03, -0.011, 1.9]\n", ""),
                                 "muscles.moment_arm.rows: 5 entries for the 6 muscles of muscles.names"),
    "negative mass": (("m2: 1.0", "m2: -1.0"), "skeleton.m2: -1.0: Input should be greater than 0"),
    "zero length": (("l1: 0.3", "l1: 0"), "skeleton.l1: 0: Input should be greater than 0"),
    "a wrist key on arm26": (("  m2: 1.0\n", "  m2: 1.0\n  m3: 0.4\n"), "skeleton.m3: unknown key"),
}


@pytest.mark.parametrize("name", BAD_MODELS)
def test_a_bad_model_file_is_one_line_naming_its_key(tmp_path: Path, name: str):
    (old, new), expected = BAD_MODELS[name]
    text = (CONFIGS / "model.yaml").read_text()
    text = new + text if old == "arm26" else text.replace(old, new, 1)
    (tmp_path / "model.yaml").write_text(text)
    (tmp_path / "task.yaml").write_text(MINIMAL.format(model="model.yaml"))
    message = _one_error(tmp_path / "task.yaml")
    assert expected in message and "\n" not in message


def test_arm3_takes_one_value_per_state_and_joint(tmp_path: Path):
    task = load_task(CONFIGS / "reach-arm3.yaml")
    assert task.model.layout.n_states == 6 and len(task.initial_covariance) == 6
    with pytest.raises(ConfigError, match=r"initial_covariance: 4 values for the 6 states of model arm3"):
        task.with_changes(initial_covariance=[1e-4] * 4)
    with pytest.raises(ConfigError, match=r"start.joints: 2 angles for the 3 joints of model arm3"):
        task.with_changes(start={"joints": [0.4, 2.1]})
    with pytest.raises(ConfigError, match=r"start.joints: \[0.4, 2.1, 1.2\] is outside the joint range: .*wrist \(-1.047, 0.942\)"):
        task.with_changes(start={"joints": [0.4, 2.1, 1.2]})
    # a task that leaves the per-state keys out takes the model's defaults
    activation = load_task(CONFIGS / "reach-activation.yaml")
    assert activation.initial_covariance == (2e-4, 1e-4, 1e-7, 1e-7) + (1e-6,) * 6
    assert activation.solver.covariance_scale == (1e-2, 1e-2, 1e-1, 1e-1) + (1e-2,) * 6
