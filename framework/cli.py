"""Command line: ``mvmocap run|plugins|generate ...`` (see ``mvmocap --help``)."""

from __future__ import annotations

import inspect
import itertools
import sys
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path

from framework.config_check import check_run_config, check_top_level
from framework.errors import ConfigError, MvmocapError
from framework.registry import NONE, default_registry, did_you_mean, nested_defaults
from framework.stages import POST_STAGES, STAGES

HELP = """\
mvmocap: markerless motion capture of interacting people from calibrated cameras.

usage: mvmocap COMMAND [ARGS]

commands:
  run [OVERRIDES]      run the pipeline (Hydra overrides; -m for a sweep)
  plugins              list every stage and its registered plugins with parameters
  generate dataset=NAME out=DIR [--force] [OVERRIDES]
                       write a dataset (e.g. the synthetic studio) in the on-disk format
                       (a non-empty DIR needs --force, which deletes it first)
  aggregate SWEEP_DIR [--metric KEY] [--param KEY]
                       collect a sweep's runs into aggregate.csv and metric-vs-parameter PNGs
{extra}
examples:
  mvmocap run                                          # synthetic handshake, default plugins
  mvmocap run dataset=synthetic_kick segmentation=connected_components
  mvmocap run segmentation.k=5 frames.stop=4 pose=none
  mvmocap run dataset=folder dataset.path=/data/take1
  mvmocap run -m segmentation.k=0.1,1,10 hydra/launcher=joblib
  mvmocap run segmentation.name=my_plugin +segmentation.alpha=2   # entry-point plugin, no YAML
  mvmocap generate dataset=synthetic_handshake out=/tmp/handshake
  mvmocap aggregate multirun/2026-12-12/10-00-00 --metric segmentation.voxel_accuracy

Every run writes config.yaml, frames.csv, metrics.json and run.json into its Hydra run
directory (outputs/DATE/TIME, or multirun/DATE/TIME/N for sweeps); a directory that
holds a run already is refused unless output.overwrite=true. Ctrl-C stops after the
current frame, writes the partial results (run.json: complete=false) and exits 130.
"""

EXTRA_COMMANDS: dict[str, tuple[str, str]] = {
    "render": (
        "framework.render:main",
        "RUN_DIR [--camera N|all] [--video] [--ply] [--gt]\n"
        f"{'':23s}overlay PNGs, MP4 per camera and PLY voxels/skeletons of a run"),
    "chunked": (
        "framework.chunks:main",
        "[KEY=VALUE ...] --chunks K --out DIR [--workers W] [--backend ray|process]\n"
        f"{'':23s}one long take in parallel chunks cut where the people stand apart,\n"
        f"{'':23s}ids matched across chunks, joined into one run"),
    "convert-calibration": (
        "framework.cli_tools:convert_calibration_main",
        "IN OUT [--force] [--units mm]\n"
        f"{'':23s}convert a calibration (toml / EasyMocap intri+extri.yml / json /\n"
        f"{'':23s}Qualisys qca.txt) to toml / EasyMocap / json"),
    "colours": (
        "framework.cli_tools:colours_main",
        "TAKE [KEY=VALUE ...] --out FILE.npz [--force]\n"
        f"{'':23s}learn skin/shoe colours from a take; writes the model + a preview PNG"),
    "show-rig": (
        "framework.cli_tools:show_rig_main",
        "CALIB_OR_DATASET [--bounds x0 y0 z0 x1 y1 z1] [--frame N] [--out rig.png]\n"
        f"{'':23s}plot cameras and capture volume; outline the volume in every view"),
    "export": (
        "framework.exports:main",
        "RUN --format bvh|trc|c3d|json [--up y|z] [--units m|cm|mm] [--out DIR] [--force]\n"
        f"{'':23s}write a run's poses as BVH / TRC / C3D / per-frame JSON (RUN/exports/)"),
    "plate": (
        "framework.cli_tools:plate_main",
        "TAKE [--samples K] [--frame N] [--sheet PNG] [--force]\n"
        f"{'':23s}estimate background plates from the take -> TAKE/background/<camera>.png"),
    "calibrate": (
        "framework.calibrate:main",
        "intrinsics|extrinsics|rig ... --board SPEC --out FILE [--force]\n"
        f"{'':23s}calibrate cameras from checkerboard / ChArUco photos or videos"),
    "sync": (
        "framework.sync:main",
        "TAKE [--max-offset K] [--frames N] [--out FILE] [--force]\n"
        f"{'':23s}estimate per-camera frame offsets from motion -> TAKE/sync.toml"),
    "view": (
        "framework.viewer:main",
        "RUN_DIR [--save FILE.rrd] [--camera N|all] [--force]\n"
        f"{'':23s}time-scrubbed 3D view of a run in rerun (or a .rrd recording)"),
    "live": (
        "framework.live:main",
        "--source S ... --calibration FILE | --take DIR [--udp|--tcp|--osc H:P] [--view]\n"
        f"{'':23s}the pipeline online on camera streams / replayed videos; poses as JSON"),
}
"""name -> ("module:function", help line) for commands provided by other modules."""


def conf_dir() -> Path:
    """The Hydra config directory: ``conf/`` beside ``framework/`` in a checkout (also an
    editable install), else the copy a wheel ships as the data package
    ``framework.conf``; works from any working directory."""
    checkout = Path(__file__).resolve().parent.parent / "conf"
    if (checkout / "config.yaml").is_file():
        return checkout
    return Path(str(resources.files("framework") / "conf"))


# --------------------------------------------------------------------------- overrides


def _split_flags(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Separate Hydra's own flags (-m, --cfg job, ...) from config overrides."""
    flags, overrides = [], []
    it = iter(argv)
    with_value = {"--cfg", "-c", "--package", "-p", "--config-dir", "-cd", "--config-name",
                  "-cn", "--config-path", "-cp", "--info", "-i"}
    for a in it:
        if a.startswith("-"):
            flags.append(a)
            if a in with_value:
                nxt = next(it, None)
                if nxt is not None:
                    flags.append(nxt)
        else:
            overrides.append(a)
    return flags, overrides


def _yaml_exists(stage: str, option: str) -> bool:
    """``conf/STAGE/OPTION.yaml`` selects a plugin (``_NAME.yaml`` files are shared
    parts that plugin YAMLs include, not plugins)."""
    return not option.startswith("_") and (conf_dir() / stage / f"{option}.yaml").is_file()


def group_options(stage: str) -> list[str]:
    """The selectable YAMLs of a stage's config group (without the ``_NAME`` parts)."""
    return sorted(p.stem for p in (conf_dir() / stage).glob("*.yaml")
                  if not p.stem.startswith("_"))


def normalise_overrides(overrides: Sequence[str]) -> list[str]:
    """Rewrite ``STAGE.name=X`` so that it selects plugin X cleanly.

    With a YAML for X it becomes ``STAGE=X`` (X's defaults apply); without one (a plugin
    from an entry point) the stage's default YAML is dropped (``~STAGE``) and
    ``+STAGE.name=X`` added, so the default plugin's parameters do not leak into X.
    """
    groups = {o.split("=", 1)[0].lstrip("+~") for o in overrides if "=" in o}
    out = []
    for o in overrides:
        key, _, value = o.partition("=")
        stage, _, leaf = key.partition(".")
        if leaf == "name" and stage in STAGES + POST_STAGES and "," not in value \
                and stage not in groups:
            if _yaml_exists(stage, value) or value == NONE:
                out.append(f"{stage}={value}")
            else:
                out += [f"~{stage}", f"+{stage}.name={value}"]
        else:
            out.append(o)
    return out


def _check_group_choices(overrides: Sequence[str]) -> None:
    """``STAGE=X`` must name a YAML in conf/STAGE/ (else list what exists)."""
    registry = None
    for o in overrides:
        key, _, value = o.partition("=")
        if key.startswith(("+", "~")) or "." in key or "/" in key \
                or key not in STAGES + POST_STAGES:
            continue
        for option in value.split(","):
            option = option.strip()
            if _yaml_exists(key, option):
                continue
            registry = registry or default_registry()
            known = group_options(key)
            if option in registry.names(key):
                raise ConfigError(
                    f"{key} plugin {option!r} has no YAML in conf/{key}/; "
                    f"select it with {key}.name={option}"
                )
            registry.get(key, option)  # raises with the registered names
            raise ConfigError(f"unknown {key} config {option!r}; available: {', '.join(known)}")


def _sweep_combinations(overrides: Sequence[str], limit: int = 32) -> list[list[str]]:
    """Expand simple comma sweeps (``a.b=1,2``) into concrete override lists."""
    choices = []
    for o in overrides:
        key, eq, value = o.partition("=")
        if eq and "," in value and not value.strip().startswith(("[", "{", "range(")):
            choices.append([f"{key}={v}" for v in value.split(",")])
        else:
            choices.append([o])
    return [list(c) for c in itertools.islice(itertools.product(*choices), limit)]


def compose(overrides: Sequence[str]):
    """Compose the config with Hydra's compose API (no run directory)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base=None):
        return hydra_compose(config_name="config", overrides=list(overrides))


def validate(overrides: Sequence[str]) -> None:
    """Fail with one line (ConfigError) on unknown plugins or parameters.

    Comma sweeps are expanded (a config may switch multirun on itself, e.g. an
    ``+experiment``), and ``hydra.*`` overrides are left to Hydra.
    """
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    _check_group_choices(overrides)
    registry = default_registry()
    plain = [o for o in overrides if not o.lstrip("+~").startswith("hydra.")]
    plain += _config_sweep(plain)
    for combo in _sweep_combinations(plain):
        try:
            cfg = compose(combo)
        except (HydraException, OmegaConfBaseException) as exc:
            raise ConfigError(_explain_compose_error(combo, exc)) from None
        check_config(cfg, registry)


def _config_sweep(overrides: Sequence[str]) -> list[str]:
    """The sweep a config declares itself (``hydra.sweeper.params`` of an
    ``+experiment``) as ``key=a,b,c`` overrides, so that every point is validated too;
    keys the command line sets, and sweeps that are not plain lists (``range(...)``,
    ``choice(...)``), are left out."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    if not any(o.lstrip("+").startswith("experiment") for o in overrides):
        return []
    first = _sweep_combinations(overrides, limit=1)[0]
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base=None):
            cfg = hydra_compose(config_name="config", overrides=first,
                                return_hydra_config=True)
        params = cfg.hydra.sweeper.get("params") or {}
    except (HydraException, OmegaConfBaseException):
        return []  # validate() reports the composition error itself
    finally:
        GlobalHydra.instance().clear()
    given = {o.split("=", 1)[0].lstrip("+~") for o in overrides if "=" in o}
    return [f"{k}={v}" for k, v in params.items()
            if k not in given and v is not None and not any(c in str(v) for c in "()[]{}")]


def check_config(cfg, registry=None) -> None:
    """Check the top-level values (seed, frames, output) and every configured stage's
    name, parameters and their values against the registry (``check_run_config``)."""
    check_run_config(cfg, registry or default_registry())


def _explain_compose_error(overrides: Sequence[str], exc: Exception) -> str:
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    for o in overrides:
        key = o.partition("=")[0]
        stage, _, param = key.partition(".")
        if stage in STAGES + POST_STAGES and param and param.count(".") <= 1 \
                and f"'{key}'" in str(exc):
            try:
                cfg = compose([x for x in overrides if x != o])
                spec = default_registry().get(stage, str(cfg[stage]["name"]))
            except Exception:
                break
            group, _, sub = param.partition(".")
            keys = spec.nested().get(group)
            if sub and keys is not None:  # a key of a nested sub-config
                return (
                    f"{stage} plugin {spec.name!r} has no parameter {param!r}; "
                    f"{stage}.{group} accepts: {', '.join(keys)}{did_you_mean(sub, keys)} "
                    f"(a new key needs a leading '+': +{key}=...)"
                )
            if sub and group in spec.parameters():
                break
            accepted = ", ".join(spec.parameters()) or "(no parameters)"
            return (
                f"{stage} plugin {spec.name!r} has no parameter {group!r}; it accepts: "
                f"{accepted}{did_you_mean(group, spec.parameters())} "
                f"(a new key needs a leading '+': +{key}=...)"
            )
    return f"bad override: {msg}"


# --------------------------------------------------------------------------- commands


def _help_template_override() -> str:
    """Override of Hydra's help page whose config groups are ``group_options`` (Hydra
    lists every YAML of a group, also the ``_NAME`` parts that are not plugins)."""
    from omegaconf import OmegaConf

    def template(header: str, footer: str) -> str:
        groups = sorted(p.name for p in conf_dir().iterdir()
                        if p.is_dir() and not p.name.startswith(("_", ".")))
        listed = "\n".join(f"{g}: {', '.join(group_options(g))}" for g in groups
                            if group_options(g))
        return (f"{header}\n== Configuration groups ==\nCompose your configuration from "
                f"those groups (group=option)\n\n{listed}\n\n\n== Config ==\nOverride "
                f"anything in the config (foo.bar=value)\n\n$CONFIG\n\n{footer}")

    if not OmegaConf.has_resolver("mvmocap_help"):
        OmegaConf.register_new_resolver("mvmocap_help", template)
    return "hydra.help.template='${mvmocap_help:${hydra.help.header},${hydra.help.footer}}'"


def _override_value(overrides: Sequence[str], key: str) -> str | None:
    """The value of the last ``key=VALUE`` (or ``+key=VALUE``) override, else None."""
    found = None
    for o in overrides:
        k, eq, value = o.lstrip("+").partition("=")
        if eq and k == key:
            found = value
    return found


def _check_run_dirs(flags: Sequence[str], overrides: Sequence[str]) -> None:
    """Refuse an explicit ``hydra.run.dir`` / ``hydra.sweep.dir`` that holds a finished
    run, before Hydra writes into it (``run_pipeline`` checks each job's directory too)."""
    from framework.pipeline import finished_run_marker

    overwrite = str(_override_value(overrides, "output.overwrite")).lower() == "true"
    if overwrite:
        return
    multirun = any(f in ("-m", "--multirun") for f in flags)
    run_dir = _override_value(overrides, "hydra.sweep.dir" if multirun else "hydra.run.dir")
    if not run_dir or "${" in run_dir:
        return
    dirs = [Path(run_dir)]
    if multirun and Path(run_dir).is_dir():
        dirs = sorted(p for p in Path(run_dir).iterdir() if p.is_dir())
    for d in dirs:
        marker = finished_run_marker(d)
        if marker is not None:
            raise ConfigError(
                f"{d} already holds a run ({marker.name}); choose another "
                f"{'hydra.sweep.dir' if multirun else 'hydra.run.dir'}, or pass "
                "output.overwrite=true to replace it")


def cmd_run(argv: Sequence[str]) -> int:
    import hydra

    flags, overrides = _split_flags(argv)
    if any(f in ("-h", "--help", "--hydra-help") for f in flags):
        sys.argv = ["mvmocap run", *flags]
    overrides = normalise_overrides(overrides)
    if any(f in ("-h", "--help") for f in flags):
        overrides.append(_help_template_override())
    if not any(f in ("-h", "--help", "--hydra-help", "--cfg", "-c", "--info", "-i")
               for f in flags):
        validate(overrides)
        _check_run_dirs(flags, overrides)

    @hydra.main(config_path=str(conf_dir()), config_name="config", version_base=None)
    def _task(cfg) -> float:
        from hydra.core.hydra_config import HydraConfig

        from framework.pipeline import run_pipeline

        out_dir = Path(HydraConfig.get().runtime.output_dir)
        try:
            summary = run_pipeline(cfg, out_dir, progress=bool(cfg.output.progress))
        except MvmocapError as exc:
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(2)
        if summary.reason == "interrupted":
            print(f"interrupted after {len(summary.rows)} of {summary.frames_total} frames; "
                  f"partial results in {out_dir} (run.json: complete=false)", file=sys.stderr)
            sys.exit(130)
        print_summary(summary, out_dir)
        return float(summary.metrics.get("frames", 0))

    sys.argv = ["mvmocap", *flags, *overrides]
    _task()
    return 0


def print_summary(summary, out_dir: Path) -> None:
    """The end-of-run summary: the metrics that apply (a metric no frame had a value for,
    e.g. every ground-truth metric on a take without ground truth, is not shown), the
    stage times, then what the run saw and its warnings (``framework.diagnostics``)."""
    import math

    from framework.diagnostics import summary_lines

    metrics = {k: v for k, v in summary.metrics.items() if math.isfinite(v)}
    shown = {k: v for k, v in metrics.items() if not k.startswith("time_ms.")}
    shown.update({k: v for k, v in metrics.items() if k.count(".") == 1
                  and k.startswith("time_ms.")})
    print(f"run directory: {out_dir}")
    for k in sorted(shown):
        print(f"  {k:40s} {shown[k]:10.4g}")
    print("what the run saw (run.json counts):")
    for line in summary_lines(summary.run_info()):
        print(line)


def cmd_plugins(argv: Sequence[str]) -> int:
    registry = default_registry()
    for stage in STAGES + POST_STAGES:
        print(f"{stage}:")
        names = registry.names(stage)
        if not names:
            print("    (none registered)")
        for name in names:
            spec = registry.get(stage, name)
            yaml = "" if _yaml_exists(stage, name) else "   [no YAML: select with "\
                f"{stage}.name={name}]"
            print(f"  {name:22s} {spec.summary}{yaml}")
            params = spec.parameters()
            if params:
                print(f"  {'':22s}   params: {_shown_parameters(params)}")
    return 0


def _shown_parameters(params: dict) -> str:
    """``p=default, ...``; a nested sub-config as its keys, ``p.key=default``."""
    shown = []
    for p, d in params.items():
        keys = nested_defaults(d)
        if keys is not None:
            shown += [f"{p}.{k}={v!r}" for k, v in keys.items()]
        else:
            shown.append(p if d is inspect.Parameter.empty else f"{p}={d!r}")
    return ", ".join(shown)


def cmd_generate(argv: Sequence[str]) -> int:
    from framework.dataset_io import write_dataset

    force = "--force" in argv
    argv = [a for a in argv if a != "--force"]
    out = [a.partition("=")[2] for a in argv if a.startswith("out=")]
    if not out or not out[0]:
        raise ConfigError("generate needs out=DIR, e.g. mvmocap generate "
                          "dataset=synthetic_handshake out=/tmp/handshake")
    target = Path(out[-1])
    if target.exists() and not target.is_dir():
        raise ConfigError(f"{target}: exists and is not a directory; choose another out=DIR")
    non_empty = target.is_dir() and any(target.iterdir())
    if non_empty and not force:
        raise ConfigError(f"{target} is not empty; choose another out=DIR, or pass --force "
                          "to delete it and write the take afresh")
    overrides = normalise_overrides([a for a in argv if not a.startswith("out=")])
    _check_group_choices(overrides)
    try:
        cfg = compose(overrides)
    except Exception as exc:  # Hydra / OmegaConf composition errors
        from hydra.errors import HydraException
        from omegaconf.errors import OmegaConfBaseException

        if not isinstance(exc, HydraException | OmegaConfBaseException):
            raise
        raise ConfigError(_explain_compose_error(overrides, exc)) from None
    check_top_level(cfg)
    registry = default_registry()
    dataset = registry.build("dataset", cfg.dataset, seed=int(cfg.seed))
    if non_empty:
        import shutil

        shutil.rmtree(target)
    path = write_dataset(dataset, Path(out[0]), progress=bool(cfg.output.progress))
    print(f"wrote {len(dataset)} frames x {len(dataset.rig)} views to {path}")
    return 0


COMMANDS: dict[str, Callable[[Sequence[str]], int]] = {
    "run": cmd_run,
    "plugins": cmd_plugins,
    "generate": cmd_generate,
    "aggregate": lambda argv: _resolve("framework.aggregate:main")(argv),
}


def _resolve(target: str) -> Callable[[Sequence[str]], int]:
    import importlib

    mod, _, fn = target.partition(":")
    return getattr(importlib.import_module(mod), fn)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = "".join(f"  {n} {h}\n" for n, (_, h) in EXTRA_COMMANDS.items())
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(HELP.format(extra=extra))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name in COMMANDS:
        fn = COMMANDS[name]
    elif name in EXTRA_COMMANDS:
        fn = _resolve(EXTRA_COMMANDS[name][0])
    else:
        print(f"error: unknown command {name!r}; commands: "
              f"{', '.join([*COMMANDS, *EXTRA_COMMANDS])} (see mvmocap --help)", file=sys.stderr)
        return 2
    try:
        return int(fn(rest) or 0)
    except MvmocapError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
