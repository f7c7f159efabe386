"""Every configuration value is checked against its declared type before anything is built
(issue 15, items 14 and 15): one line naming the parameter, exit status 2."""

from __future__ import annotations

import dataclasses
import inspect
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pytest
from conftest import mvmocap, one_error_line

from framework.config_check import (
    TOP_LEVEL,
    Range,
    check_top_level,
    check_value,
    describe,
    factory_annotations,
    mismatch,
)
from framework.errors import ConfigError
from framework.registry import Registry, default_registry, nested_defaults
from framework.stages import SegmentationStage


def cli_error(capsys, *argv: str) -> str:
    """``mvmocap ARGV`` in this process (the checks run before Hydra starts): exit
    status 2 and one ``error:`` line on stderr, returned."""
    from framework.cli import main

    assert main(list(argv)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.mark.parametrize("overrides, words", [
    (["segmentation.k=abc"], ["parameter segmentation.k: expected a number, got 'abc'"]),
    (["reconstruction.resolution=abc"],
     ["parameter reconstruction.resolution: expected an integer", "got 'abc'"]),
    (["frames.stop=abc"], ["parameter frames.stop: expected an integer", "got 'abc'"]),
    (["frames.stop=1e9"], ["parameter frames.stop: expected an integer", "1000000000.0",
                           "write 1000000000"]),
    (["dataset=synthetic_cmu_handshake", "dataset.stop=1e9"],
     ["parameter dataset.stop: expected an integer", "write 1000000000"]),
    (["seed=abc"], ["parameter seed: expected an integer", "got 'abc'"]),
    (["output.progress=maybe"], ["parameter output.progress: expected true or false"]),
    (["blobs.fusion.min_views=abc"],
     ["parameter blobs.fusion.min_views: expected an integer or auto, got 'abc'"]),
    (["pose.masks=visible"],
     ["parameter pose.masks: expected one of amodal, projection, got 'visible'"]),
    (["projection=none", "pose.calibrate=0"],  # a stage after a switched-off one
     ["parameter pose.calibrate: expected true or false, got 0"]),
    (["segmentation.kk=1"], ["has no parameter 'kk'", "did you mean 'k'?"]),
    (["-m", "segmentation.k=0.1,abc", "pose=none"],  # every sweep point, before any runs
     ["parameter segmentation.k: expected a number, got 'abc'"]),
])
def test_bad_value_is_one_line_exit_2(tmp_path, capsys, overrides, words):
    run = tmp_path / "run"
    line = cli_error(capsys, "run", *overrides, f"hydra.run.dir={run}",
                     f"hydra.sweep.dir={run}")
    for w in words:
        assert w in line, (w, line)
    assert not run.exists()  # refused before Hydra made a run directory


def test_generate_checks_values_too(tmp_path, capsys):
    line = cli_error(capsys, "generate", "dataset=synthetic_handshake",
                     "dataset.num_frames=abc", f"out={tmp_path / 'take'}")
    assert "parameter dataset.num_frames: expected an integer, got 'abc'" in line
    assert not (tmp_path / "take").exists()


def test_real_subprocess_exits_2_with_the_line(tmp_path):
    """The entry point's own path: a separate process, exit status 2, no traceback."""
    run = tmp_path / "run"
    r = mvmocap("run", "pose.calibrate=no", f"hydra.run.dir={run}", cwd=tmp_path)
    one_error_line(r, "parameter pose.calibrate: expected true or false, got 'no'")
    assert not run.exists()


# ------------------------------------------------------------------ sweeps and jobs


def test_an_experiments_own_sweep_is_expanded_for_validation():
    from framework.cli import _config_sweep

    (sweep,) = _config_sweep(["+experiment=k_sweep"])
    key, _, values = sweep.partition("=")
    assert key == "segmentation.k" and len(values.split(",")) == 7
    assert _config_sweep(["+experiment=k_sweep", "segmentation.k=3"]) == []  # CLI wins
    assert _config_sweep(["segmentation.k=3"]) == []


def test_run_pipeline_checks_before_building_or_writing(tmp_path):
    """Each job of a multirun (and every script) goes through ``run_pipeline``."""
    from framework.cli import compose
    from framework.pipeline import run_pipeline

    cfg = compose(["pose.calibrate=no", "frames.stop=1"])
    with pytest.raises(ConfigError, match=r"parameter pose.calibrate: expected true or "
                                          r"false, got 'no'"):
        run_pipeline(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------ the validator


def _message(tp: Any, value: Any, where: str = "s.p") -> str:
    with pytest.raises(ConfigError) as exc:
        check_value(where, tp, value)
    text = str(exc.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize("tp, good", [
    (bool, [True, False, np.bool_(True)]),
    (int, [0, -3, np.int64(7)]),
    (float, [1, 2.5, np.float32(1.5), float("inf")]),
    (str, ["x", ""]),
    (Path, ["/tmp/x", Path("/tmp")]),
    (int | None, [None, 4]),
    (Literal["a", "b"], ["a", "b"]),
    (Literal[6, 26], [6, 26]),
    (Sequence[float], [[], [1, 2.5], (1.0,), np.zeros(3)]),
    (tuple[float, float, float], [[1, 2, 3], (0.0, 0.0, 0.0)]),
    (tuple[int, ...], [[], [1, 2, 3, 4]]),
    (Mapping[str, int], [{}, {"torso": 150}]),
    (dict, [{"a": "anything"}]),
    (Any, ["no", 1.5, None]),
    (int | list[int], [64, [32, 32, 48]]),
    (Annotated[int, Range(min=0, max=10)], [0, 10]),
    (typing.Callable, ["anything: the factory decides"]),
])
def test_values_that_fit(tp, good):
    for value in good:
        check_value("s.p", tp, value)
        assert mismatch(tp, value, "s.p") is None


@pytest.mark.parametrize("tp, value, expected", [
    (bool, "no", "parameter s.p: expected true or false, got 'no'"),
    (bool, "true", "expected true or false, got 'true'"),
    (bool, 1, "expected true or false, got 1"),
    (int, "abc", "parameter s.p: expected an integer, got 'abc'"),
    (int, 1.5, "expected an integer, got 1.5"),
    (int, 1e9, "got 1000000000.0 (a number with a decimal point or an exponent is not an "
               "integer; write 1000000000)"),
    (int, True, "expected an integer, got True"),
    (float, "abc", "expected a number, got 'abc'"),
    (float, False, "expected a number, got False"),
    (str, 2024, "expected a string, got 2024 (quote a number meant as text"),
    (int | None, "x", "expected an integer or null, got 'x'"),
    (Literal["amodal", "projection"], "visible",
     "expected one of amodal, projection, got 'visible'"),
    (Literal[6, 26], 6.0, "expected one of 6, 26, got 6.0"),
    (Literal[6, 26], True, "expected one of 6, 26"),
    (Sequence[float], "abc", "parameter s.p: expected a list of numbers, got 'abc'"),
    (Sequence[float], [1.0, "x"], "parameter s.p[1]: expected a number, got 'x'"),
    (tuple[float, float, float], [1, 2], "expected a list of 3 numbers, got [1, 2]"),
    (tuple[tuple[float, float, float], tuple[float, float, float]] | None,
     [[0, 0, 0], [1, 1, "top"]], "parameter s.p[1][2]: expected a number, got 'top'"),
    (Mapping[str, int], {"torso": 1.5}, "parameter s.p.torso: expected an integer, got 1.5"),
    (Mapping[str, int], [1], "expected a mapping of integers"),
    (int | list[int], [32, "x"], "parameter s.p[1]: expected an integer, got 'x'"),
    (int | list[int], "abc", "expected an integer or a list of integers, got 'abc'"),
    (Annotated[int, Range(min=1)], 0, "expected an integer >= 1, got 0"),
    (Annotated[float, Range(0, 1)], 1.5, "expected a number in 0..1, got 1.5"),
])
def test_values_that_do_not_fit(tp, value, expected):
    assert expected in _message(tp, value)


@dataclasses.dataclass
class _Sub:
    gate: float = 0.5
    views: int = 3


def test_nested_dataclass_fields_are_checked():
    check_value("blobs.fusion", _Sub, {"gate": 1, "views": 2})
    check_value("blobs.fusion", _Sub | Mapping[str, Any] | None, _Sub())
    assert "parameter blobs.fusion.views: expected an integer, got 'x'" in _message(
        _Sub | Mapping[str, Any] | None, {"views": "x"}, "blobs.fusion")
    assert _message(_Sub, {"view": 1}, "blobs.fusion") == (
        "parameter blobs.fusion.view: blobs.fusion has no key 'view'; it accepts: gate, "
        "views (did you mean 'views'?)")
    assert describe(_Sub | Mapping[str, Any] | None) == "a mapping with keys gate, views or null"


def test_describe_reads_as_english():
    assert describe(bool) == "true or false"
    assert describe(list[list[float]]) == "a list of lists of numbers"
    assert describe(tuple[int, int]) == "a list of 2 integers"
    assert describe(Literal["auto"] | None) == "auto or null"
    assert describe(Sequence[float | None] | None) == "a list of numbers or nulls or null"


def test_a_plugins_declared_bound_is_enforced():
    """A third-party plugin can bound a number with ``Annotated[..., Range]``."""

    class Bounded(SegmentationStage):
        def __init__(self, levels: Annotated[int, Range(1, 64)] = 4) -> None:
            super().__init__()
            self.levels = levels

        def __call__(self, result):  # pragma: no cover - never run
            raise NotImplementedError

    reg = Registry(builtins=False, entry_points=False)
    reg.add("segmentation", "bounded", Bounded)
    assert reg.build("segmentation", {"name": "bounded", "levels": 64}).levels == 64
    with pytest.raises(ConfigError, match=r"parameter segmentation.levels: expected an "
                                          r"integer in 1..64, got 1000000000$"):
        reg.build("segmentation", {"name": "bounded", "levels": 1_000_000_000})


# ------------------------------------------------------------------ the registry's own types


def _specs():
    return [s for s in default_registry().specs() if s.source.startswith("plugins.")]


def test_every_annotation_of_every_plugin_resolves():
    """An annotation left as a string (a name the module does not define) would switch
    validation off for that parameter."""
    for spec in _specs():
        for p, tp in factory_annotations(spec.factory).items():
            assert not isinstance(tp, str), (spec.stage, spec.name, p, tp)
            for nested in (spec.nested().get(p) or {}):
                fields = typing.get_type_hints(type(spec.parameters()[p]))
                assert not isinstance(fields[nested], str), (spec.name, p, nested)


def test_every_default_of_every_plugin_passes_its_own_annotation():
    """Catches a wrong annotation: the plugin's own default must fit it, and so must
    every field of a nested sub-config's dataclass default. (The values of every plugin
    YAML pass too: ``test_cli.test_every_config_composes_and_matches_its_plugin`` runs
    ``check_config``, which checks them.)"""
    checked = 0
    for spec in _specs():
        annotations = factory_annotations(spec.factory)
        for p, default in spec.parameters().items():
            if default is inspect.Parameter.empty:
                continue
            check_value(f"{spec.stage}.{p}", annotations[p], default)
            keys = nested_defaults(default)
            if keys is not None:  # as a mapping, the way a YAML gives it
                check_value(f"{spec.stage}.{p}", type(default), keys)
            checked += 1
    assert checked > 100


def test_every_literal_value_is_accepted_by_its_plugin():
    """A ``Literal`` lists only values the plugin takes (building with each one works)."""
    reg = default_registry()
    tried = 0
    for spec in _specs():
        if spec.stage == "dataset":  # datasets read takes; their literals are checked above
            continue
        for p, tp in factory_annotations(spec.factory).items():
            args = [a for a in typing.get_args(tp) if typing.get_origin(a) is Literal]
            values = typing.get_args(tp) if typing.get_origin(tp) is Literal else \
                [v for a in args for v in typing.get_args(a)]
            for v in values:
                reg.build(spec.stage, {"name": spec.name, p: v})
                tried += 1
    assert tried >= 20


def test_top_level_defaults_pass_and_every_key_has_a_type():
    from framework.config_check import _primary_defaults

    defaults = _primary_defaults()
    check_top_level(defaults)
    assert {"seed", "frames", "output"} <= set(defaults)
    for key in TOP_LEVEL:
        assert key in defaults, key
    with pytest.raises(ConfigError, match=r"parameter frames.step: expected an integer "
                                          r">= 1 or null, got 0"):
        check_top_level({"frames": {"step": 0}})
    with pytest.raises(ConfigError, match=r"frames has no key 'stpo'; it accepts: start, "
                                          r"stop, step \(did you mean 'stop'\?\)"):
        check_top_level({"frames": {"stpo": 3}})
    check_top_level({"output": {"a_key_another_change_reads": 1}, "particles": 50})


def test_the_shorthands_plugins_take_are_in_their_annotations():
    """One number for every particle-filter level; a Path for a folder take."""
    reg = default_registry()
    reg.check("pose", {"name": "particle_filter", "particles": 200, "rounds": {"arms": 2}})
    reg.check("dataset", {"name": "folder", "path": Path("/take"), "bounds": "auto"})
    reg.check("reconstruction", {"name": "visual_hull", "resolution": [32, 32, 48],
                                 "bounds": np.array([[-1, -1, 0], [1, 1, 2.0]])})
    with pytest.raises(ConfigError, match=r"parameter pose.particles.arms: expected an "
                                          r"integer, got 'many'"):
        reg.check("pose", {"name": "particle_filter", "particles": {"arms": "many"}})


def test_unknown_parameter_suggests_the_close_name():
    reg = default_registry()
    with pytest.raises(ConfigError, match=r"no parameter 'calibrat'.*did you mean 'calibrate'"):
        reg.check("pose", {"name": "particle_filter", "calibrat": True})
    with pytest.raises(ConfigError, match=r"'fusion.min_view'.*did you mean 'min_views'"):
        reg.check("blobs", {"name": "skin_color", "fusion": {"min_view": 2}})

