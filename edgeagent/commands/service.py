"""edgeagent service: render and install the systemd unit (systemd/edgeagent.service)."""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from edgeagent.commands._common import add_json, print_json, say
from edgeagent.errors import BadInputError, EdgeAgentError

HELP = "install the systemd service (renders systemd/edgeagent.service with real paths)"

__all__ = ["TEMPLATE", "UnitParams", "default_executable", "render_unit", "install_unit", "primary_group",
           "prepare_config_dir"]

#: The unit template in the source tree.
TEMPLATE = Path(__file__).resolve().parents[2] / "systemd" / "edgeagent.service"
UNIT_NAME = "edgeagent.service"
_PLACEHOLDER = re.compile(r"\{(edgeagent|config|user|group)\}")
_GPU_DEVICES = (
    "/dev/nvidiactl",
    "/dev/nvidia-uvm",
    "/dev/nvidia-uvm-tools",
    "/dev/nvidia-modeset",
    "char-nvidia-frontend",
    "char-nvidia-uvm",
)
_HOME_PREFIXES = ("/home/", "/root/", "/run/user/")


@dataclass(frozen=True)
class UnitParams:
    """What the template needs: the command that runs edgeagent (the absolute path of its script, or
    ``(python, "-m", "edgeagent")``), the config's absolute path, the user and group to run as, and
    whether NVIDIA GPUs must be reachable."""

    edgeagent: str | tuple[str, ...]
    config: str
    user: str = "edgeagent"
    group: str = ""
    gpu: bool = False
    #: Extra writable folders (``site.state_dir`` / ``storage.database`` outside /var/lib/edgeagent).
    read_write_paths: tuple[str, ...] = ()


def default_executable() -> tuple[str, ...]:
    """The ``edgeagent`` script next to this interpreter (a venv's bin/), else the one on PATH, else
    ``python -m edgeagent`` with this interpreter."""
    beside = Path(sys.executable).parent / "edgeagent"
    if beside.is_file() and os.access(beside, os.X_OK):
        return (str(beside.absolute()),)
    found = shutil.which("edgeagent")
    if found:
        return (str(Path(found).absolute()),)
    return (str(Path(sys.executable).absolute()), "-m", "edgeagent")


def _quote(value: str) -> str:
    # systemd splits ExecStart= on whitespace unless quoted; % starts a specifier.
    value = value.replace("%", "%%")
    return f'"{value}"' if any(c.isspace() for c in value) else value


def render_unit(params: UnitParams, template: str | None = None) -> str:
    """Return the unit text for ``params`` (the template is :data:`TEMPLATE` unless given).

    Adjustments: ``--gpu`` opens the NVIDIA device nodes (MemoryDenyWriteExecute is off in every variant:
    the plane sweep's kernel is JIT-compiled, see the template); an executable under /home or /root gets
    ``ProtectHome=read-only`` (``yes`` would hide it from systemd).
    """
    if template is None:
        try:
            template = TEMPLATE.read_text(encoding="utf-8")
        except OSError as exc:
            raise EdgeAgentError(f"{TEMPLATE}: cannot read the unit template ({exc}); run from a source checkout") from None
    argv = (params.edgeagent,) if isinstance(params.edgeagent, str) else tuple(params.edgeagent)
    for name, value in (("the edgeagent executable", argv[0]), ("--config", params.config)):
        if not os.path.isabs(value):
            raise BadInputError(f"{name}: systemd needs an absolute path, got {value!r}")
    if not re.fullmatch(r"[a-z_][a-z0-9_-]*\$?", params.user):
        raise BadInputError(f"--user: {params.user!r} is not a valid user name")
    values = {
        "edgeagent": " ".join(_quote(p) for p in argv),
        "config": _quote(params.config),
        "user": params.user,
        "group": params.group or primary_group(params.user) or params.user,
    }
    # Placeholders are filled on setting lines only; the template's own header says what it is.
    lines = []
    for line in template.splitlines(keepends=True):
        if line.startswith("# TEMPLATE:"):
            lines.append(f"# Rendered by `edgeagent service install` for user {values['user']}, group {values['group']},\n"
                         f"# config {params.config}. Edit the template (systemd/edgeagent.service) or re-run the install.\n")
        elif line.startswith("#"):
            lines.append(line)
        else:
            lines.append(_PLACEHOLDER.sub(lambda m: values[m.group(1)], line))
    text = "".join(lines)
    if params.gpu:
        gpu = ["PrivateDevices=no", "DevicePolicy=closed", *(f"DeviceAllow={d} rw" for d in _GPU_DEVICES)]
        text = re.sub(r"^PrivateDevices=yes$", "\n".join(gpu), text, count=1, flags=re.M)
    if any((p + "/").startswith(_HOME_PREFIXES) for p in (argv[0], params.config)):
        text = re.sub(r"^ProtectHome=yes$", "ProtectHome=read-only", text, count=1, flags=re.M)
    if params.read_write_paths:
        lines = "\n".join(f"ReadWritePaths={_quote(p)}" for p in params.read_write_paths)
        text = re.sub(r"^(ProtectSystem=strict)$", rf"\1\n{lines}", text, count=1, flags=re.M)
    return text


def primary_group(user: str) -> str | None:
    """The name of ``user``'s primary group (``nobody`` -> ``nogroup`` on Debian), None when the user or
    its group is unknown here."""
    import grp
    import pwd

    try:
        return grp.getgrgid(pwd.getpwnam(user).pw_gid).gr_name
    except KeyError:
        return None


def prepare_config_dir(config: Path, group: str) -> list[str]:
    """Make the config's folder ``root:group`` 0750 (created when missing) and, when it exists, the config
    ``root:group`` 0640: readable by the service, writable by root only. Returns what was done, one line
    each. Needs root (anything else cannot chown to root); the folder's parents are created 0755."""
    import grp

    try:
        gid = grp.getgrnam(group).gr_gid
    except KeyError:
        raise BadInputError(f"group {group!r} does not exist") from None
    done = []
    folder = config.parent
    try:
        if not folder.is_dir():
            folder.mkdir(parents=True, mode=0o755)
            done.append(f"created {folder}")
        os.chown(folder, 0, gid)
        folder.chmod(0o750)
        done.append(f"{folder}: root:{group} 0750")
        if config.is_file():
            os.chown(config, 0, gid)
            config.chmod(0o640)
            done.append(f"{config}: root:{group} 0640")
    except PermissionError as exc:
        raise EdgeAgentError(f"{exc.filename or folder}: cannot set root:{group} ({exc.strerror}); run as root") from None
    except OSError as exc:
        raise EdgeAgentError(f"{exc.filename or folder}: {exc.strerror or exc}") from None
    return done


def _user_exists(user: str) -> bool:
    import pwd

    try:
        pwd.getpwnam(user)
    except KeyError:
        return False
    return True


def _create_user(user: str) -> None:
    cmd = ["useradd", "--system", "--user-group", "--no-create-home", "--home-dir", "/var/lib/edgeagent",
           "--shell", "/usr/sbin/nologin", user]
    try:
        subprocess.run(cmd, check=True, capture_output=True, text=True)
    except FileNotFoundError:
        raise EdgeAgentError("useradd not found: create the service user by hand") from None
    except subprocess.CalledProcessError as exc:
        raise EdgeAgentError(f"{' '.join(cmd)} failed: {exc.stderr.strip() or exc.returncode}") from None


def _config_paths(config: str) -> tuple[str, ...]:
    """Writable folders the config asks for beyond the StateDirectory (empty if it cannot be read)."""
    from edgeagent.config import load_config
    from edgeagent.errors import ConfigError

    try:
        cfg = load_config(config)
    except ConfigError:
        return ()
    out = []
    for folder in (cfg.state_path, cfg.database_path.parent):
        p = str(folder.absolute())
        if p != "/var/lib/edgeagent" and not p.startswith("/var/lib/edgeagent/") and p not in out:
            out.append(p)
    return tuple(out)


def install_unit(
    params: UnitParams,
    dest: Path = Path("/etc/systemd/system"),
    *,
    create_user: bool = False,
    reload: bool = True,
) -> Path:
    """Write the rendered unit to ``dest/edgeagent.service`` (mode 0644) and return its path.

    The service user must exist unless ``create_user`` (then ``useradd --system`` makes it). When ``dest``
    is the system unit folder and systemd runs, ``systemctl daemon-reload`` follows.
    """
    if not _user_exists(params.user):
        if not create_user:
            raise BadInputError(
                f"--user: user {params.user!r} does not exist: add --create-user, or create it with "
                f"useradd --system --user-group --no-create-home --shell /usr/sbin/nologin {params.user}"
            )
        _create_user(params.user)
    text = render_unit(params)
    if not dest.is_dir():
        raise BadInputError(f"--dest: {dest} is not a folder")
    target = dest / UNIT_NAME
    tmp = target.with_suffix(".service.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.chmod(0o644)
        tmp.replace(target)
    except OSError as exc:
        raise EdgeAgentError(f"{target}: cannot write the unit: {exc} (run as root, or pass --dest)") from None
    if reload and dest.resolve() == Path("/etc/systemd/system") and Path("/run/systemd/system").is_dir():
        subprocess.run(["systemctl", "daemon-reload"], check=False)
    return target


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="service_command", metavar="SUBCOMMAND", required=True)
    i = sub.add_parser("install", help="render and install edgeagent.service")
    i.add_argument("--config", metavar="PATH", default="/etc/edgeagent/site.toml", help="site config the service runs with")
    i.add_argument("--user", metavar="NAME", default="edgeagent", help="user the service runs as (default edgeagent)")
    i.add_argument("--create-user", action="store_true", help="create the user (useradd --system) if it is missing")
    i.add_argument("--dest", metavar="DIR", default="/etc/systemd/system", help="folder to install the unit into")
    i.add_argument("--gpu", action="store_true", help="allow the NVIDIA device nodes (CUDA/TensorRT execution providers)")
    i.add_argument("--print", action="store_true", help="print the rendered unit on stdout and install nothing")
    i.add_argument("--no-config-dir", action="store_true",
                   help="leave the config's folder alone (by default, as root: root:<group> 0750, the config 0640)")
    add_json(i)


def main(args: argparse.Namespace) -> int:
    config = str(Path(args.config).absolute())
    params = UnitParams(
        edgeagent=default_executable(),
        config=config,
        user=args.user,
        gpu=args.gpu,
        read_write_paths=_config_paths(config) if Path(config).is_file() else (),
    )
    if args.print:
        sys.stdout.write(render_unit(params))
        return 0
    if not Path(config).is_file():
        say(f"warning: {config} does not exist yet; put the site config there before starting the service")
    target = install_unit(params, Path(args.dest), create_user=args.create_user)
    group = primary_group(params.user) or params.user
    done: list[str] = []
    if os.geteuid() == 0 and not args.no_config_dir:
        done = prepare_config_dir(Path(config), group)
    if args.json:
        print_json({"unit": str(target), "edgeagent": list(params.edgeagent), "config": config, "user": params.user,
                    "group": group, "gpu": params.gpu, "config_dir": done})
    say(f"installed {target}")
    for line in done:
        say(f"  {line}")
    if not done:
        say(f"next: install -d -m 750 -o root -g {group} {Path(config).parent}; "
            f"install -m 640 -o root -g {group} site.toml {config}")
    elif not Path(config).is_file():
        say(f"next: install -m 640 -o root -g {group} site.toml {config}")
    say("then: systemctl enable --now edgeagent")
    return 0
