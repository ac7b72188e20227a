"""The use cases of safelearn: what the command line, the demo and the benchmarks call.

    relearn    plan (or load a plan), execute it on the simulated drifted arm with the
               journal, fit, save RUN_DIR, check the result in simulation
    plan       a certified campaign plan for a robot in a scene
    certify    task certificates of a run's model and of the nominal model
    simulate   the certified joints of the tasks on the simulated drifted arm
    report     report.html / .md / .json of a run, from its files
    demo       all of it on the shipped default scenario

Each returns a typed result (a frozen dataclass with ``to_json()`` and ``text()``);
the files they write are those results' JSON.
"""

from .certified import (
    certify,
    certify_workspace,
    load_run,
    report,
    simulate,
)
from .mission import DEMO_SCENES, DemoResult, Say, clear_demo_dir, demo
from .probing import probed_knots
from .relearning import DEFAULT_SCENE, plan, relearn
from .run import MAX_REMEASURES
from .summaries import RelearnSummary, StoppedSummary

__all__ = ["DEFAULT_SCENE", "DEMO_SCENES", "MAX_REMEASURES", "DemoResult",
           "RelearnSummary", "Say", "StoppedSummary", "certify", "certify_workspace",
           "clear_demo_dir", "demo", "load_run", "plan", "probed_knots", "relearn", "report",
           "simulate"]
