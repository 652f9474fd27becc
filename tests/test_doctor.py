"""``csdream doctor``: one line per check, a fix for each failure, exit 1 when the default preset cannot run."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from csdream_cli import doctor


def _doctor(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "csdream_cli", "doctor", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=300, check=False)


def test_doctor_reports_every_check_and_passes_where_the_default_preset_runs():
    proc = _doctor("--no-render", "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    names = [c["name"] for c in report["checks"]]
    assert names[:6] == ["python", "torch", "cpu", "cuda", "c++ compiler", "preset quickstart"]
    assert report["default_preset"] == "quickstart" and report["default_preset_runs"] is True
    assert {c["status"] for c in report["checks"]} <= {"ok", "info", "warn"}
    assert not any(n.startswith("render ") for n in names)  # --no-render
    assert any(n.startswith("extra ") for n in names) and "plugins" in names


def test_a_missing_cxx_compiler_fails_the_default_preset_with_a_fix_and_exit_1(tmp_path):
    proc = _doctor("--no-render", env={"PATH": str(tmp_path), "CXX": ""})
    assert proc.returncode == 1
    out = " ".join(proc.stdout.split())
    assert "fail c++ compiler" in out and "fix: install g++" in out and "agent.compile=off" in out
    assert "default preset (quickstart): cannot run" in out and "Traceback" not in proc.stderr


def test_a_broken_rendering_back_end_is_one_failed_line_naming_the_packages():
    # a real child process that cannot start MuJoCo rendering (an invalid MUJOCO_GL)
    result, error = doctor.render_probe("no_such_backend", timeout=120)
    assert result is None and "MUJOCO_GL" in error
    check = doctor.check_rendering("egl", probe=lambda backend: (None, error))
    assert check.status == "fail" and check.needed_for == "dmc" and "libegl1" in check.fix
    # a rendering failure does not stop the default preset
    assert doctor.default_preset_runs([check])


def test_an_all_black_frame_is_a_warning_not_a_pass():
    frame = {"import_and_load_s": 1.0, "first_render_s": 0.5, "render_s": 0.01, "shape": [64, 64, 3], "mean": 0.0}
    check = doctor.check_rendering("osmesa", probe=lambda backend: (frame, ""))
    assert check.status == "warn" and "all black" in check.detail and "libosmesa6" in check.fix


def test_doctor_renders_a_dmc_frame_with_egl_on_this_machine():
    check = doctor.check_rendering("egl")
    assert check.status == "ok", check
    assert "64x64 DMC frame" in check.detail
