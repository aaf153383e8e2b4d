"""The arrows between edgeagent's rooms (docs/architecture.md), checked on the source with an AST walk.

Every ``import edgeagent.X...`` / ``from edgeagent.X... import`` anywhere in a module (top level, inside a
function, under ``TYPE_CHECKING``) is an arrow from the module's room to room X. Importing by string
(``importlib.import_module``, the pointmap registry) is how a lower room names a plug-in above it
without depending on it, and is not an arrow.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "edgeagent"

#: Modules every room may import: no stage, no I/O beyond their own.
FOUNDATION = {"errors", "redact", "geometry", "config", "logs", "sdnotify", "jsonio", "console", "cloudops", "plyio",
              "manifest", "timefmt", "records", "maps", "progress_bars", "contrast", "__init__"}

#: room -> the rooms (besides FOUNDATION and itself) it imports, exactly: an arrow is here only while some
#: module uses it (test_every_allowed_arrow_is_used). Stages never import the daemon, the dashboard, the
#: simulator, the benches or the CLI.
ALLOWED: dict[str, set[str]] = {
    "capture": set(),
    "pointmap": set(),
    "retrieval": {"pointmap"},
    "survey": {"pointmap", "retrieval"},
    "registration": {"pointmap", "survey"},
    "store": set(),
    "monitor": {"store"},
    "export": {"store", "survey"},
    "densify": {"survey", "registration"},
    "sitemodel": {"store", "survey"},
    "progress": {"sitemodel", "store"},
    "notify": {"store"},
    "http": {"store"},
    "sim": {"pointmap", "survey"},
    "oneshot": {"daemon", "export", "pointmap", "registration", "retrieval", "survey"},
    "schedule": set(),
    "daemon": {"capture", "densify", "http", "monitor", "notify", "pointmap", "progress", "registration", "retrieval", "schedule",
              "sitemodel", "store", "survey"},
    "tui": {"store", "export"},
    "doctor": {"notify", "retrieval"},
    "bench": {"daemon", "capture", "densify", "oneshot", "pointmap", "progress", "registration", "retrieval", "sim",
              "sitemodel", "store", "survey", "tui"},
    # The rest of the system runs in the subprocesses it starts; the bench's survey similarity carries the
    # simulator's AOI and masts into a bundle of another frame (--reference).
    "demo": {"bench", "capture"},
    "commands": {"daemon", "demo", "doctor", "export", "oneshot", "pointmap", "progress", "sim", "sitemodel", "store",
                 "survey", "tui"},
    "cli": set(),  # it names edgeagent.commands.<name> by string (importlib), which is not an arrow
    "__main__": {"cli"},
}
for _name in FOUNDATION:
    ALLOWED.setdefault(_name, set())

#: Inside a room: modules that must not import each other (shared code has a module of its own).
FORBIDDEN_WITHIN = {
    "edgeagent.registration.pnp": {"edgeagent.registration.dfm_ransac", "edgeagent.registration.baselines"},
    "edgeagent.registration.dfm_ransac": {"edgeagent.registration.pnp", "edgeagent.registration.baselines"},
}


def room_of(module: str) -> str:
    """``edgeagent.store.db`` -> ``store``; ``edgeagent`` -> ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(name: str) -> bool:
    """Whether ``edgeagent.x.y`` names a module or package of this source tree."""
    rel = PACKAGE.parent.joinpath(*name.split("."))
    return rel.is_dir() or rel.with_suffix(".py").is_file()


def imports_of(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, imported module) for every edgeagent import in ``source``, relative ones resolved.

    ``from P import n`` names module ``P.n`` when that is a module of the tree (``from edgeagent import
    store``, ``from edgeagent.registration import pnp``, ``from . import pnp``), else ``P`` itself (a
    function, class or constant of ``P``)."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "edgeagent"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base if is_package else base[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "edgeagent":
                continue
            for a in node.names:
                sub = f"{target}.{a.name}"
                found.append((node.lineno, sub if _is_module(sub) else target))
    return found


def violations(module: str, imported: list[tuple[int, str]]) -> list[str]:
    src = room_of(module)
    if src not in ALLOWED:
        return [f"{module}: room {src!r} is not in ALLOWED (add it, with its arrows, here and in docs/architecture.md)"]
    bad = []
    for line, target in imported:
        dst = room_of(target)
        if dst == src:
            if any(target == f or target.startswith(f + ".") for f in FORBIDDEN_WITHIN.get(module, ())):
                bad.append(f"{module}:{line} imports {target} (methods share code through a module of their own)")
            continue
        if dst in FOUNDATION or dst in ALLOWED[src]:
            continue
        bad.append(f"{module}:{line} imports {target}: {src} -> {dst} runs against the arrows")
    return bad


def all_modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        yield module_name(path), path


def test_every_import_runs_with_the_arrows():
    bad = []
    for module, path in all_modules():
        bad += violations(module, imports_of(path.read_text(), module, path.name == "__init__.py"))
    assert not bad, "imports against the arrows:\n" + "\n".join(bad)


@pytest.mark.parametrize(
    ("module", "target"),
    [
        ("edgeagent.registration.oneshot", "edgeagent.sim.pointmap_model"),
        ("edgeagent.registration.oneshot", "edgeagent.export"),
        ("edgeagent.registration.oneshot", "edgeagent.retrieval.retriever"),
        ("edgeagent.pointmap.onnx_model", "edgeagent.sim.pointmap_model"),
        ("edgeagent.store.read", "edgeagent.monitor.rules"),
        ("edgeagent.bench.pointmap", "edgeagent.commands._common"),
        ("edgeagent.bench.survey", "edgeagent.commands._common"),
        ("edgeagent.registration.pnp", "edgeagent.registration.dfm_ransac"),
        ("edgeagent.tui.app", "edgeagent.daemon.agent"),
        ("edgeagent.capture.reader", "edgeagent.daemon"),
        ("edgeagent.registration.pnp", "edgeagent.daemon.frame_path"),
    ],
)
def test_the_known_wrong_way_imports_are_caught(module, target):
    assert violations(module, [(1, target)])


def test_relative_and_lazy_imports_are_seen():
    source = "def f():\n    from ..sim import generate\n    import edgeagent.tui.app\n"
    found = imports_of(source, "edgeagent.store.db", is_package=False)
    assert [t for _, t in found] == ["edgeagent.sim.generate", "edgeagent.tui.app"]
    assert len(violations("edgeagent.store.db", found)) == 2


def test_from_a_package_import_a_module_names_the_module():
    source = ("from . import pnp\nfrom edgeagent.registration import dfm_ransac, register_frame\n"
              "from edgeagent import store\nfrom edgeagent.sim.cloud import read_ply\n")
    found = [t for _, t in imports_of(source, "edgeagent.registration.baselines", is_package=False)]
    assert found == ["edgeagent.registration.pnp", "edgeagent.registration.dfm_ransac", "edgeagent.registration",
                     "edgeagent.store", "edgeagent.sim.cloud"]
    # ``from . import dfm_ransac`` inside pnp is a method importing another: caught as such.
    assert violations("edgeagent.registration.pnp", imports_of("from . import dfm_ransac\n", "edgeagent.registration.pnp",
                                                                is_package=False))


def test_every_allowed_arrow_is_used():
    used: dict[str, set[str]] = {}
    for module, path in all_modules():
        src = room_of(module)
        for _, target in imports_of(path.read_text(), module, path.name == "__init__.py"):
            dst = room_of(target)
            if dst != src and dst not in FOUNDATION:
                used.setdefault(src, set()).add(dst)
    unused = {room: sorted(arrows - used.get(room, set())) for room, arrows in ALLOWED.items()}
    unused = {room: arrows for room, arrows in unused.items() if arrows}
    assert not unused, f"arrows no module uses (drop them here and in docs/architecture.md): {unused}"


def test_a_new_room_must_be_placed():
    assert "not in ALLOWED" in violations("edgeagent.newroom.x", [])[0]
