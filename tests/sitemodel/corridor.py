"""A walking line and a wall on the tiny synthetic site (tests/sitemodel/scene.py): the frames of the
occupied-share tests, and of the model saved before ``passes`` was kept (tests/sitemodel/data/).

It uses only what every version of :class:`SiteModel` has (``create``, ``fuse``), so the model of the same
frames can be fused by an older edgeagent (tests/sitemodel/test_occupied_share.py says how the saved one was
made).
"""

from __future__ import annotations

import numpy as np

from tests.sitemodel.scene import BOX, CAM_A, CAM_B, see

#: The worker's spot on its walking line: 0.5 x 0.4 x 1.75 m, seen by both cameras, hiding nothing of WALL.
WORKER = (np.array([-3.0, 0.5, 0.0]), np.array([-2.5, 0.9, 1.75]))
#: The new wall (the tests' box), built in round WALL_FROM and standing since.
WALL = BOX
WALL_FROM = 5
#: Rounds of both cameras, 60 s apart; the first BEFORE show the empty site (the baseline is after them).
ROUNDS = 25
BEFORE = 3
STEP = 60.0
#: The rounds in which a worker stands on the spot: crossing it now and then, then working there for the last
#: three (so its log-odds is above 0 and no frame has seen through it since: the "gone" rule cannot act).
WORKER_ROUNDS = frozenset({3, 9, 15, 22, 23, 24})


def corridor_rounds(model, rounds: range = range(ROUNDS), worker_rounds=WORKER_ROUNDS, wall_from: int = WALL_FROM,
                    wall=WALL) -> float:
    """Fuse ``rounds`` of both cameras into ``model`` (round i at ``(i + 1) * STEP`` s); returns the time between
    the empty site and the first worker (the baseline of ``changes``)."""
    for i in rounds:
        t = (i + 1) * STEP
        boxes = ([WORKER] if i in worker_rounds else []) + ([wall] if i >= wall_from else [])
        for cam, name in ((CAM_A, "a"), (CAM_B, "b")):
            model.fuse(see(cam, boxes, noise_m=0.02, seed=int(t) + len(name)), cam[0], t, name, seed=i)
    return BEFORE * STEP + 30.0
