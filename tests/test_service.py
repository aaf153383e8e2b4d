"""The systemd unit: rendering, installing into a folder, systemd-analyze, and the MDWE check."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import textwrap

import pytest

from edgeagent.cli import main as cli_main
from edgeagent.commands.service import TEMPLATE, UnitParams, install_unit, render_unit
from edgeagent.errors import BadInputError

EXE = "/opt/edgeagent/venv/bin/edgeagent"
CFG = "/etc/edgeagent/site.toml"


def _lines(text: str) -> set[str]:
    return {line.strip() for line in text.splitlines() if line.strip() and not line.startswith("#")}


def test_render_fills_every_placeholder():
    text = render_unit(UnitParams(edgeagent=EXE, config=CFG, user="edgeagent"))
    lines = _lines(text)
    assert f"ExecStart={EXE} run --config {CFG}" in lines
    assert {"User=edgeagent", "Group=edgeagent", "Type=notify", "NotifyAccess=main", "Restart=on-failure"} <= lines
    assert {"StateDirectory=edgeagent", "ProtectSystem=strict", "ProtectHome=yes"} <= lines
    # systemd makes a ConfigurationDirectory= root:root 0750: the service user could not read its config.
    assert not any(line.startswith("ConfigurationDirectory") for line in lines)
    assert {"PrivateDevices=yes", "CapabilityBoundingSet=", "NoNewPrivileges=yes"} <= lines
    # numba's JIT (the plane sweep's kernel) needs writable-then-executable memory; its cache outlives a start.
    assert {"MemoryDenyWriteExecute=no", "CacheDirectory=edgeagent", "Environment=NUMBA_CACHE_DIR=%C/edgeagent/numba"} <= lines
    assert "{" not in text and "}" not in text  # no placeholder left, in settings or comments
    header = text.splitlines()[:3]
    assert header[0].startswith("# edgeagent:") and "TEMPLATE" not in text
    assert header[1] == "# Rendered by `edgeagent service install` for user edgeagent, group edgeagent,"
    assert not any(line.startswith("DeviceAllow=") for line in lines)


def test_render_for_gpus_opens_only_the_nvidia_nodes():
    lines = _lines(render_unit(UnitParams(edgeagent=EXE, config=CFG, gpu=True)))
    assert "PrivateDevices=no" in lines and "DevicePolicy=closed" in lines and "MemoryDenyWriteExecute=no" in lines
    allowed = {line.split("=", 1)[1] for line in lines if line.startswith("DeviceAllow=")}
    assert allowed and all("nvidia" in a for a in allowed)


def test_render_adjusts_for_home_spaces_and_extra_state_dirs():
    text = render_unit(UnitParams(edgeagent="/home/ops/my venv/bin/edgeagent", config="/srv/site 1.toml",
                                  read_write_paths=("/data/edgeagent",)))
    lines = _lines(text)
    assert "ProtectHome=read-only" in lines
    assert 'ExecStart="/home/ops/my venv/bin/edgeagent" run --config "/srv/site 1.toml"' in lines
    assert "ReadWritePaths=/data/edgeagent" in lines


def test_render_rejects_relative_paths_and_bad_users():
    with pytest.raises(BadInputError, match="absolute path"):
        render_unit(UnitParams(edgeagent=EXE, config="site.toml"))
    with pytest.raises(BadInputError, match="not a valid user name"):
        render_unit(UnitParams(edgeagent=EXE, config=CFG, user="Bad User"))


def test_install_into_a_folder(tmp_path):
    target = install_unit(UnitParams(edgeagent=EXE, config=CFG, user="root"), tmp_path)
    assert target == tmp_path / "edgeagent.service"
    assert oct(target.stat().st_mode & 0o777) == "0o644"
    assert f"ExecStart={EXE} run --config {CFG}" in target.read_text()
    with pytest.raises(BadInputError, match="does not exist: add --create-user"):
        install_unit(UnitParams(edgeagent=EXE, config=CFG, user="no-such-user-xyz"), tmp_path)


def test_cli_print_uses_this_interpreters_script(capsys, tmp_path):
    cfg = tmp_path / "site.toml"
    cfg.write_text('[site]\nstate_dir = "/data/site-a"\n')
    assert cli_main(["service", "install", "--print", "--config", str(cfg)]) == 0
    lines = _lines(capsys.readouterr().out)
    exec_line = next(line for line in lines if line.startswith("ExecStart="))
    assert exec_line.endswith(f"run --config {cfg}") and "edgeagent" in exec_line
    assert "ReadWritePaths=/data/site-a" in lines  # the config's state_dir is made writable


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_verify_accepts_the_unit(tmp_path):
    for gpu in (False, True):
        unit = tmp_path / "edgeagent.service"
        # /bin/sh stands in for the script so that verify's "executable exists" check is meaningful.
        unit.write_text(render_unit(UnitParams(edgeagent="/bin/sh", config=CFG, gpu=gpu)))
        done = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        assert "edgeagent.service" not in done.stderr, done.stderr  # no warning about our unit


_MDWE_CHECK = textwrap.dedent(
    """
    import ctypes, mmap, sys
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN (Linux >= 6.3)
        sys.exit(77)
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        sys.exit("W+X mapping was allowed: MDWE is not in force")
    except OSError:
        pass
    import cv2, numpy as np, onnxruntime as ort, sqlite3
    from onnx import TensorProto, helper
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 32, 32])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, None)
    w = helper.make_tensor("w", TensorProto.FLOAT, [4, 3, 3, 3], np.ones(108, np.float32))
    g = helper.make_graph([helper.make_node("Conv", ["x", "w"], ["c"]), helper.make_node("Relu", ["c"], ["y"])], "g", [x], [y], [w])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    s = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
    assert s.run(None, {"x": np.ones((1, 3, 32, 32), np.float32)})[0].shape == (1, 4, 30, 30)
    img = (np.arange(240 * 320 * 3) % 255).astype(np.uint8).reshape(240, 320, 3)
    assert cv2.imdecode(cv2.imencode(".jpg", img)[1], 1).shape == img.shape
    cv2.SIFT_create().detect(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    np.linalg.svd(np.ones((50, 50)))
    sqlite3.connect(":memory:").execute("select 1")
    print("ok")
    """
)


def test_memory_deny_write_execute_does_not_break_the_cpu_stack():
    """ONNX Runtime (CPU), OpenCV and numpy run under MemoryDenyWriteExecute (a site that does not densify
    may turn it back on in a drop-in)."""
    done = subprocess.run([sys.executable, "-c", _MDWE_CHECK], capture_output=True, text=True, timeout=120,
                          env={"OMP_NUM_THREADS": "2", "PATH": "/usr/bin:/bin"})
    if done.returncode == 77:
        pytest.skip("this kernel has no PR_SET_MDWE")
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


_MDWE_SWEEP = textwrap.dedent(
    """
    import ctypes, sys
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN (Linux >= 6.3)
        sys.exit(77)
    try:
        from edgeagent.densify.sweep_kernel import warm_up  # llvmlite checks at numba's import already
        warm_up()
    except PermissionError as exc:
        print("refused:", exc)
        sys.exit(0)
    print("ran")
    """
)


def test_the_sweep_kernel_cannot_run_under_memory_deny_write_execute(tmp_path):
    """Why the unit has MemoryDenyWriteExecute=no: the JIT's code cannot be made executable under it, not
    even from a warm cache (an empty one here, so that a compile is attempted either way)."""
    env = {"PATH": "/usr/bin:/bin", "NUMBA_CACHE_DIR": str(tmp_path / "numba"), "PYTHONPATH": str(TEMPLATE.parent.parent)}
    done = subprocess.run([sys.executable, "-c", _MDWE_SWEEP], capture_output=True, text=True, timeout=300, env=env)
    if done.returncode == 77:
        pytest.skip("this kernel has no PR_SET_MDWE")
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith("refused:") and "executable memory" in done.stdout, done.stdout


def test_template_is_in_the_source_tree():
    assert TEMPLATE.is_file() and "{edgeagent} run --config {config}" in TEMPLATE.read_text()


def test_render_with_python_m_edgeagent():
    lines = _lines(render_unit(UnitParams(edgeagent=("/usr/bin/python3", "-m", "edgeagent"), config=CFG)))
    assert f"ExecStart=/usr/bin/python3 -m edgeagent run --config {CFG}" in lines


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
@pytest.mark.parametrize("gpu", [False, True])
def test_security_exposure_stays_at_most_3(tmp_path, gpu):
    unit = tmp_path / "edgeagent.service"
    unit.write_text(render_unit(UnitParams(edgeagent="/bin/sh", config=CFG, gpu=gpu)))
    done = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(unit)], capture_output=True, text=True)
    match = re.search(r"Overall exposure level for edgeagent\.service: ([0-9.]+)", done.stdout + done.stderr)
    if match is None and "offline" in done.stderr:
        pytest.skip("this systemd-analyze has no --offline (systemd < 250)")
    assert match, done.stdout[-1000:] + done.stderr[-1000:]
    assert float(match.group(1)) <= 3.0


def test_group_is_the_users_primary_group_not_its_name():
    import grp
    import pwd

    from edgeagent.commands.service import primary_group

    nobody = pwd.getpwnam("nobody")
    want = grp.getgrgid(nobody.pw_gid).gr_name  # "nogroup" on Debian: there is no group "nobody"
    assert primary_group("nobody") == want
    lines = _lines(render_unit(UnitParams(edgeagent=EXE, config=CFG, user="nobody")))
    assert "User=nobody" in lines and f"Group={want}" in lines
    assert primary_group("no-such-user-xyz") is None


def test_the_config_folder_is_made_readable_by_the_service_group_only(tmp_path):
    import grp
    import os
    import stat

    from edgeagent.commands.service import prepare_config_dir

    if os.geteuid() != 0:
        pytest.skip("chown to root needs root")
    group = grp.getgrgid(os.getgid()).gr_name if os.getgid() != 0 else "nogroup"
    gid = grp.getgrnam(group).gr_gid
    config = tmp_path / "etc" / "edgeagent" / "site.toml"
    done = prepare_config_dir(config, group)  # the folder does not exist yet
    folder = config.parent
    st = folder.stat()
    assert stat.S_IMODE(st.st_mode) == 0o750 and st.st_uid == 0 and st.st_gid == gid
    assert done[0] == f"created {folder}"
    config.write_text("[site]\n")
    config.chmod(0o644)
    prepare_config_dir(config, group)
    st = config.stat()
    assert stat.S_IMODE(st.st_mode) == 0o640 and st.st_uid == 0 and st.st_gid == gid
    with pytest.raises(BadInputError, match="does not exist"):
        prepare_config_dir(config, "no-such-group-xyz")
