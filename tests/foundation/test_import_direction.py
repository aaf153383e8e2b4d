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
FOUNDATION = {"errors", "redact", "geometry", "config", "logs", "sdnotify", "jsonio", "console", "__init__"}

STAGES = {"capture", "retrieval", "pointmap", "registration", "survey", "store", "monitor", "export"}
FUTURE_STAGES = {"densify", "sitemodel", "notify", "http"}

#: room -> the rooms (besides FOUNDATION and itself) it may import. Stages never import the daemon, the
#: dashboard, the simulator, the benches or the CLI.
ALLOWED: dict[str, set[str]] = {
    "capture": set(),
    "pointmap": set(),
    "retrieval": {"pointmap"},
    "survey": {"pointmap", "retrieval"},
    "registration": {"pointmap", "survey"},
    "store": set(),
    "monitor": {"store"},
    "export": {"store", "survey"},
    "densify": {"pointmap", "survey", "registration"},
    "sitemodel": {"store", "survey", "registration"},
    "notify": {"store", "monitor"},
    "http": {"store", "monitor", "notify"},
    "sim": {"pointmap", "survey"},
    "oneshot": STAGES | FUTURE_STAGES | {"daemon"},
    "schedule": set(),
    "daemon": STAGES | FUTURE_STAGES | {"schedule"},
    "tui": {"store", "export"},
    "doctor": STAGES | FUTURE_STAGES,
    "bench": STAGES | FUTURE_STAGES | {"daemon", "sim", "oneshot", "tui"},
    "demo": STAGES | FUTURE_STAGES | {"daemon", "sim", "tui"},
    "commands": STAGES | FUTURE_STAGES | {"daemon", "sim", "tui", "bench", "demo", "doctor", "oneshot"},
    "cli": {"commands"},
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


def imports_of(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, imported module) for every edgeagent import in ``source``, relative ones resolved."""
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
            if target == "edgeagent":  # ``from edgeagent import store`` (a room) or ``__version__``
                for a in node.names:
                    is_room = (PACKAGE / a.name).is_dir() or (PACKAGE / f"{a.name}.py").is_file()
                    found.append((node.lineno, f"edgeagent.{a.name}" if is_room else "edgeagent"))
            else:
                found.append((node.lineno, target))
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
    assert [t for _, t in found] == ["edgeagent.sim", "edgeagent.tui.app"]
    assert len(violations("edgeagent.store.db", found)) == 2


def test_a_new_room_must_be_placed():
    assert "not in ALLOWED" in violations("edgeagent.newroom.x", [])[0]
