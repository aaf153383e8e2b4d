#!/usr/bin/env python3
"""Run docs/service.md's install steps as written, into a temporary root prefix, and check the result.

No container: the fenced ``sh`` block under "## Install" is read from the docs, and each line runs with
bash after four rewrites that keep it the same command:

- ``sudo`` is dropped (this runs as root, as the steps do);
- ``/etc/...`` becomes ``ROOT/etc/...`` and ``service install`` gets ``--dest ROOT/etc/systemd/system``;
- the service user ``edgeagent`` becomes a throw-away system user (created by the steps' own
  ``--create-user`` and removed at the end), so that the machine's accounts are left as they were;
- ``systemctl``/``journalctl`` need systemd as PID 1: ``systemctl enable`` becomes
  ``systemd-analyze verify`` of the installed unit (where it exists), the read-only ones are reported.

Then it checks what a fresh Debian would have: the unit in place and naming the config, the config's
folder ``root:<user> 0750``, the config ``root:<user> 0640``, the service user able to read the config and
``nobody`` not. Exit 0 when every step ran and every check held; 1 with the failing step or check.

    sudo .venv/bin/python scripts/check_install_steps.py [--docs docs/service.md] [--keep]
"""

from __future__ import annotations

import argparse
import grp
import os
import pwd
import re
import secrets
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

#: A config the steps install: one camera whose URL holds a password (the reason for 0640).
SITE_TOML = """\
[site]
name = "install-check"
reference = "/var/lib/edgeagent/reference"

[[cameras]]
name = "crane-north"
url = "rtsp://viewer:s3cret@127.0.0.1:8554/crane"
"""


def install_block(docs: Path) -> list[str]:
    """The command lines of the first ``sh`` block after the "## Install" heading (comments dropped)."""
    text = docs.read_text()
    at = text.find("\n## Install")
    if at < 0:
        raise SystemExit(f"{docs}: no '## Install' section")
    m = re.search(r"```sh\n(.*?)```", text[at:], re.S)
    if m is None:
        raise SystemExit(f"{docs}: no ```sh block under '## Install'")
    lines = []
    for raw in m.group(1).splitlines():
        line = raw.split("  #", 1)[0].strip()  # a trailing comment after two spaces
        if line and not line.startswith("#"):
            lines.append(line)
    return lines


def rewrite(line: str, root: Path, user: str) -> tuple[str | None, str]:
    """``(command to run or None, what was done to the line)``."""
    cmd = re.sub(r"^sudo\s+", "", line)
    if re.match(r"(systemctl\s+(status|is-active)|journalctl)\b", cmd):
        return None, "skipped (reads a running systemd)"
    m = re.match(r"systemctl\s+enable\b", cmd)
    if m:
        unit = root / "etc/systemd/system/edgeagent.service"
        if shutil.which("systemd-analyze") is None:
            return None, "skipped (no systemd-analyze)"
        return f"systemd-analyze verify {unit}", "systemctl enable -> systemd-analyze verify of the unit"
    cmd = re.sub(r"(?<![\w/.-])/etc/", f"{root}/etc/", cmd)
    cmd = re.sub(r"(--user|-g|-o)\s+edgeagent\b", lambda k: f"{k.group(1)} {user}", cmd)
    cmd = re.sub(r":edgeagent\b", f":{user}", cmd)
    if re.match(r"edgeagent\s+service\s+install\b", cmd):
        cmd += f" --dest {root}/etc/systemd/system"
    return cmd, "ran"


def check(root: Path, user: str, config: Path) -> list[str]:
    """What is wrong with the installed result (empty: nothing)."""
    problems = []
    unit = root / "etc/systemd/system/edgeagent.service"
    if not unit.is_file():
        return [f"{unit}: not installed"]
    text = unit.read_text()
    for want in (f"User={user}", f"--config {config}"):
        if want not in text:
            problems.append(f"{unit}: no '{want}'")
    gid = pwd.getpwnam(user).pw_gid
    for path, mode in ((config.parent, 0o750), (config, 0o640)):
        st = path.stat()
        if (st.st_uid, st.st_gid, stat.S_IMODE(st.st_mode)) != (0, gid, mode):
            problems.append(f"{path}: {st.st_uid}:{st.st_gid} {stat.S_IMODE(st.st_mode):o}, "
                            f"expected root:{grp.getgrgid(gid).gr_name} {mode:o}")
    for who, readable in ((user, True), ("nobody", False)):
        r = subprocess.run(["runuser", "-u", who, "--", "cat", str(config)], capture_output=True, text=True)
        if (r.returncode == 0) != readable:
            problems.append(f"{config}: {'not ' if readable else ''}readable by {who}")
    return problems


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--docs", type=Path, default=REPO / "docs/service.md")
    ap.add_argument("--keep", action="store_true", help="keep the temporary root and the user")
    args = ap.parse_args()
    if os.geteuid() != 0:
        print("check_install_steps: the install steps run as root (sudo); run this as root", file=sys.stderr)
        return 2
    root = Path(tempfile.mkdtemp(prefix="edgeagent-install-"))
    os.chmod(root, 0o755)  # the service user walks down to the config, as under /
    user = "eatest" + secrets.token_hex(3)
    (root / "etc/systemd/system").mkdir(parents=True)  # there on any Debian with systemd
    work = root / "cwd"
    work.mkdir()
    (work / "site.toml").write_text(SITE_TOML)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}")
    ok = True
    try:
        for line in install_block(args.docs):
            cmd, what = rewrite(line, root, user)
            print(f"$ {line}\n  {what}" + (f": {cmd}" if cmd and cmd != line else ""))
            if cmd is None:
                continue
            r = subprocess.run(["bash", "-euo", "pipefail", "-c", cmd], cwd=work, env=env, capture_output=True, text=True)
            if r.returncode != 0:
                print(f"  FAILED (exit {r.returncode}): {(r.stderr or r.stdout).strip()[-2000:]}")
                ok = False
                break
        if ok:
            problems = check(root, user, root / "etc/edgeagent/site.toml")
            for p in problems:
                print(f"  CHECK FAILED: {p}")
            ok = not problems
    finally:
        if not args.keep:
            subprocess.run(["userdel", user], capture_output=True)
            shutil.rmtree(root, ignore_errors=True)
    print("install steps: ok" if ok else "install steps: FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
