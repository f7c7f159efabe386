"""Hook specifications of mvmocap (pluggy project name ``mvmocap``).

A plugin is any module or object implementing one or more of these hooks, marked with
``framework.hookimpl``. Built-in plugins are the modules under ``plugins/``; other
installed distributions add theirs with an entry point in the group ``mvmocap``::

    [project.entry-points.mvmocap]
    my_segmenter = "my_package.my_module"

Both hooks are called for every registered plugin; the registry merges the answers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from framework.registry import Registry
    from framework.stages import FrameResult

hookspec = pluggy.HookspecMarker("mvmocap")


@hookspec(historic=True)
def mvmocap_register(registry: Registry) -> None:
    """Register stage implementations.

    Call ``registry.add(stage, name, factory, summary)`` once per implementation, where
    ``stage`` is one of ``framework.stages.STAGES`` (the rows of ``STAGE_TABLE``),
    ``name`` the name users select it by (``segmentation=NAME`` with a YAML in
    ``conf/<stage>/``, or ``segmentation.name=NAME`` without one), ``factory`` a class or
    function whose keyword arguments are the plugin's parameters, and ``summary`` one
    line for ``mvmocap plugins``.

    The factory of a per-frame stage returns an instance of that stage's base class in
    ``framework.stages``; the factory of a ``dataset`` returns a ``framework.stages.Dataset``.
    A factory may declare the keyword parameters ``seed`` (the run's seed) and
    ``registry`` (to build another stage from config); the runner injects them.

    Historic: a plugin registered late (a test, a notebook) is registered too.
    """


@hookspec
def mvmocap_evaluate(result: FrameResult) -> dict[str, float] | None:
    """Compute metrics for one processed frame.

    ``result.frame.gt`` holds the frame's ground truth when the dataset has it, with its
    person ids already renumbered into the estimate's ids (``framework.evaluation``); return
    ``None`` or an empty dict when what a metric needs is missing. Keys are flat,
    ``"<stage>.<metric>"`` (for example ``"segmentation.voxel_accuracy"``); a metric that
    does not apply to this frame (a touching-only metric on a frame without contact)
    is NaN, so that sequence means skip it.
    """
