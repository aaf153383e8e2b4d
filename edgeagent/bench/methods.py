"""The method labels of every bench: one label, one meaning, in every bench's rows, options and JSON.

Each bench names what it ran with a label of :data:`METHODS`; a label means the same path wherever it
appears (``bench registration``'s rows, ``bench changes``' sources, ``bench conditions``, ``pipeline``,
``soak`` and ``dense``'s ``path``). The daemon's two registration paths:

- ``pnp+densify``: ``registration.method = "pnp"``, ``densify = "mvs"`` (the daemon's weights-free default):
  pnp's pose, its cloud made dense by plane-sweep stereo;
- ``2dfm-ransac``: ``registration.method = "2dfm-ransac"`` with its default ``pose_refine = "pnp"``: the
  pointmap's Sim3 placed on pnp's pose where the two agree, on the Sim3 where pnp declines.

The others are parts of those paths or comparisons. A row whose input holds the simulator's ground truth
(its pose, its scale, a start near the true pose) carries ``uses_ground_truth: true`` in every JSON: it is a
floor or a handicapped baseline, never a figure of a method, and never a headline.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DAEMON_PATHS", "METHODS", "Method", "daemon_path", "ground_truth_flag", "RENAMED", "label_of"]


@dataclass(frozen=True)
class Method:
    """One bench label: what it runs, and what of the simulator's ground truth reaches its input (``""``: none)."""

    label: str
    meaning: str
    ground_truth: str = ""

    @property
    def uses_ground_truth(self) -> bool:
        return bool(self.ground_truth)


def _baseline(label: str, what: str, start: bool) -> Method:
    gt = "the pointmap at the GT scale" + (", a start (1, 1, 1) m and 5 deg about the vertical off the GT pose" if start else "")
    return Method(label, f"{what}, against the survey's sparse SfM cloud", gt)


_ROWS = [
    Method("pnp+densify", "pnp's pose, its cloud made dense by plane-sweep stereo (registration.method = pnp, "
                          "densify = mvs: the daemon's weights-free default)"),
    Method("pnp", "pnp's pose and its sparse SIFT tie-point cloud (registration.method = pnp, densify = none)"),
    Method("2dfm-ransac", "2DFM-RANSAC on pnp's pose (registration.method = 2dfm-ransac, pose_refine = pnp, its "
                          "default): the daemon's pointmap path"),
    Method("2dfm-ransac-sim3", "2DFM-RANSAC, the pointmap's Sim3 alone (pose_refine = none: the paper's method)"),
    Method("2dfm-ransac-sim3-unfiltered", "2DFM-RANSAC, the Sim3 alone, its cloud unfiltered (confidence only, "
                                          "cloud_filter = none)"),
    Method("gt-pose", "the simulated pointmap at the GT scale on the GT pose, confident pixels (the pointmap's "
                      "error only: a floor)", "the GT pose and scale"),
    Method("gt-pose-filtered", "as gt-pose, through the daemon's cloud filter (a floor)", "the GT pose and scale"),
    _baseline("fpfh-ransac", "FPFH features + RANSAC (open3d)", False),
    _baseline("fgr", "FPFH features + fast global registration (open3d)", False),
    _baseline("icp-p2l-0.05", "ICP point to plane, 0.05 m correspondence distance", True),
    _baseline("icp-p2l-0.25", "ICP point to plane, 0.25 m correspondence distance", True),
    _baseline("icp-p2p-0.05", "ICP point to point, 0.05 m correspondence distance", True),
    _baseline("icp-p2p-0.25", "ICP point to point, 0.25 m correspondence distance", True),
]
#: Baselines against the dense target (the GT cloud on a 5 cm grid) instead of the survey's sparse cloud.
_DENSE = [Method(m.label + "-dense", m.meaning.replace("the survey's sparse SfM cloud", "the GT cloud on a 5 cm grid"),
                 m.ground_truth + ", a target made of the GT cloud")
          for m in _ROWS if m.label.startswith(("fpfh", "fgr", "icp"))]
#: label -> Method, for every label any bench prints or writes.
METHODS: dict[str, Method] = {m.label: m for m in [*_ROWS, *_DENSE]}
#: The daemon's own registration paths (a bench headline is one of these, never a ground-truth row).
DAEMON_PATHS = ("pnp+densify", "2dfm-ransac")
#: Labels that meant something else before issue 31 -> what to ask for now (``bench registration``'s
#: ``2dfm-ransac`` was the Sim3 alone, its ``2dfm-ransac+pnp`` the daemon's path).
RENAMED = {"2dfm-ransac+pnp": "2dfm-ransac", "2dfm-ransac-unfiltered": "2dfm-ransac-sim3-unfiltered"}


def label_of(label: str) -> Method:
    """The :class:`Method` of ``label`` (KeyError naming the known labels, and the new name of a renamed one)."""
    if label in METHODS:
        return METHODS[label]
    if label in RENAMED:
        raise KeyError(f"{label!r} was renamed {RENAMED[label]!r} (one meaning per label across benches, "
                       "docs/benchmarks.md)")
    raise KeyError(f"unknown method label {label!r} (known: {', '.join(METHODS)})")


def ground_truth_flag(label: str) -> bool:
    """``uses_ground_truth`` of ``label``'s rows (every bench JSON carries it)."""
    return label_of(label).uses_ground_truth


def daemon_path(method: str, densify: str = "mvs", pose_refine: str = "pnp") -> str:
    """The label of the daemon's path for a ``[registration]`` section's ``method``, ``densify`` and
    ``pose_refine`` (``pnp`` + ``mvs`` -> ``pnp+densify``; ``2dfm-ransac`` + ``pnp`` -> ``2dfm-ransac``)."""
    if method == "pnp":
        return "pnp+densify" if densify == "mvs" else "pnp"
    if method == "2dfm-ransac":
        return "2dfm-ransac" if pose_refine == "pnp" else "2dfm-ransac-sim3"
    raise KeyError(f"registration.method {method!r}: not a daemon path (known: pnp, 2dfm-ransac)")
