#!/usr/bin/env python3
"""The project's one task runner.

    python3 build.py setup            create .venv/ (when missing) and install the project into it
    python3 build.py test [ARGS]      ruff + the whole pytest suite (ARGS go to pytest)
    python3 build.py test --fast      ruff + the unit lane: the suite without tests marked slow or blender
    python3 build.py demo [ARGS]      generate an animation from a prompt with the embedded default model
    python3 build.py lint             ruff only
    python3 build.py addon            zip the Blender add-on into dist/
    python3 build.py corpus [ARGS]    rebuild the CMU + HDM05 + ACCAD corpus from ../shared/data (see README)
    python3 build.py wheel [--check]  build dist/mdd_motion-*.whl (code, skeleton template, presets, default model);
                                      --check installs it into a fresh venv outside the checkout and runs
                                      mdd generate, features, the README's Python example and the worker there

Every command makes the environment first; that step is idempotent and takes well under a
second when nothing changed (a stamp file records what was installed). Only the standard
library is used here, so any Python 3.11 can run it.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
VENV_PYTHON = VENV / "bin" / "python"
STAMP = VENV / ".mdd-install-stamp"

# torch is installed on its own, pinned, before anything else: its CPU wheel lies on the
# project's machines, and any other spec lets pip's resolver fetch a multi-GB CUDA build.
TORCH_SPEC = "torch==2.13.0"
EXTRAS = "dev"  # pyproject.toml: test + blender + the wheel build

# Shared libraries that `import bpy` (and Workbench rendering) need, with the Debian
# packages that provide them (BLENDER.md §1).
BPY_SYSTEM_LIBS = {
    "libX11.so.6": "libx11-6",
    "libXext.so.6": "libxext6",
    "libXrender.so.1": "libxrender1",
    "libXfixes.so.3": "libxfixes3",
    "libXi.so.6": "libxi6",
    "libxkbcommon.so.0": "libxkbcommon0",
    "libSM.so.6": "libsm6",
    "libICE.so.6": "libice6",
    "libGL.so.1": "libgl1",
    "libEGL.so.1": "libegl1",
}
EXTRA_DEBIAN_PACKAGES = ["libegl-mesa0", "libgl1-mesa-dri"]


def log(message: str) -> None:
    print(f"[build] {message}", flush=True)


def run(cmd: list[str], **kwargs) -> None:
    log("$ " + " ".join(str(c) for c in cmd))
    subprocess.run(cmd, check=True, cwd=ROOT, **kwargs)


def _install_fingerprint() -> str:
    digest = hashlib.sha256()
    for name in ("pyproject.toml", "setup.py", "build.py"):
        digest.update((ROOT / name).read_bytes())
    digest.update(sys.version.encode())
    return digest.hexdigest()


def missing_system_libs() -> dict[str, str]:
    """Return {library: debian package} for the bpy libraries the dynamic loader cannot find."""
    try:
        listing = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        listing = ""
    return {lib: pkg for lib, pkg in BPY_SYSTEM_LIBS.items() if lib not in listing}


def ensure_system_libs() -> None:
    missing = missing_system_libs()
    if not missing:
        return
    packages = sorted(set(missing.values()) | set(EXTRA_DEBIAN_PACKAGES))
    if os.geteuid() == 0 and shutil.which("apt-get"):
        log(f"installing system libraries for bpy: {' '.join(packages)}")
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        run(["apt-get", "update", "-qq"], env=env)
        run(["apt-get", "install", "-y", "-qq", "--no-install-recommends", *packages], env=env)
        still = missing_system_libs()
        if still:
            raise SystemExit(f"[build] still missing after apt-get: {', '.join(still)}")
        return
    raise SystemExit(
        "[build] bpy needs these system libraries, which are missing: "
        + ", ".join(missing)
        + f"\n[build] install them as root: apt-get install --no-install-recommends {' '.join(packages)}"
    )


def ensure_venv() -> Path:
    """Create .venv/ when missing and install the project; fast no-op when already done."""
    fingerprint = _install_fingerprint()
    if VENV_PYTHON.exists() and STAMP.exists() and STAMP.read_text().strip() == fingerprint:
        return VENV_PYTHON
    if sys.version_info[:2] != (3, 11):
        raise SystemExit(f"[build] Python 3.11 is required (bpy 5.0.1 has wheels only for 3.11); this is {sys.version}")
    ensure_system_libs()
    if not VENV_PYTHON.exists():
        log(f"creating {VENV}")
        run([sys.executable, "-m", "venv", str(VENV)])
    pip = [str(VENV_PYTHON), "-m", "pip", "install", "--disable-pip-version-check", "-q"]
    run([*pip, "--upgrade", "pip>=24", "setuptools>=77", "wheel"])
    run([*pip, TORCH_SPEC])
    # --no-build-isolation: the build backend comes from the venv, so no extra download.
    run([*pip, "--no-build-isolation", "-e", f".[{EXTRAS}]", TORCH_SPEC])
    STAMP.write_text(fingerprint + "\n")
    return VENV_PYTHON


def cmd_setup(_args: list[str]) -> int:
    ensure_venv()
    log(f"environment ready: {VENV_PYTHON}")
    return 0


def cmd_lint(_args: list[str]) -> int:
    python = ensure_venv()
    return subprocess.run([str(python), "-m", "ruff", "check", "."], cwd=ROOT).returncode


FAST_LANE = ["-m", "not slow and not blender"]  # pyproject.toml's markers; CI runs the whole suite


def pytest_args(args: list[str]) -> list[str]:
    """``test``'s pytest arguments: ``--fast`` becomes the unit lane's marker filter, the rest go as they are."""
    rest = [a for a in args if a != "--fast"]
    return ["-q", *(FAST_LANE if len(rest) != len(args) else []), *rest]


def cmd_test(args: list[str]) -> int:
    python = ensure_venv()
    code = cmd_lint([])
    if code != 0:
        log("ruff found problems (see above)")
        return code
    env = dict(os.environ, PYTHONHASHSEED="0", HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
    return subprocess.run([str(python), "-m", "pytest", *pytest_args(args)], cwd=ROOT, env=env).returncode


def cmd_demo(args: list[str]) -> int:
    python = ensure_venv()
    if not args:
        args = ["--prompt", "a person walks forward and waves with the right hand"]
    out = ROOT / "outputs" / "demo"
    return subprocess.run(
        [str(python), "-m", "mdd_core", "generate", "--out", str(out), *args],
        cwd=ROOT,
        env=dict(os.environ, HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1"),
    ).returncode


def cmd_corpus(args: list[str]) -> int:
    python = ensure_venv()
    return subprocess.run([str(python), "-m", "mdd_core", "corpus", *args], cwd=ROOT).returncode


def cmd_addon(args: list[str]) -> int:
    """Build the add-on as a Blender extension zip (``blender_manifest.toml`` at its root, ``bl_info`` kept for
    the legacy path), with Blender's own extension tool from the bpy wheel, then validate it with that tool.

    The zip carries ``vendor/``: ``mdd_core``'s numpy-only part the add-on needs inside Blender (the
    SMPL-22 definitions, ``mdd_core.skeleton``) and the skeleton template. The model itself runs
    in a worker (``python -m mdd_core.worker``) or in process; see blender_addon/README.md.
    """
    import argparse
    import glob
    import importlib.util
    import tempfile
    import tomllib

    parser = argparse.ArgumentParser(prog="build.py addon", description="zip the Blender add-on (extension format)")
    parser.add_argument("--out", type=Path, default=ROOT / "dist", help="output folder (default: dist/)")
    out_dir = parser.parse_args(args).out.resolve()
    source = ROOT / "blender_addon"
    manifest = tomllib.loads((source / "blender_manifest.toml").read_text(encoding="utf-8"))

    def blender_ext() -> Path:
        """bl_pkg/cli/blender_ext.py inside the bpy wheel (standalone: runs on any Python 3.11)."""
        spec = importlib.util.find_spec("bpy")
        roots = list(spec.submodule_search_locations or []) if spec is not None else []
        roots += glob.glob(str(VENV / "lib" / "python3*" / "site-packages" / "bpy"))
        for root in roots:
            found = sorted(glob.glob(os.path.join(root, "*", "scripts", "addons_core", "bl_pkg", "cli",
                                                  "blender_ext.py")))
            if found:
                return Path(found[-1])
        ensure_venv()  # no bpy wheel anywhere yet: install the environment, then look again
        found = glob.glob(str(VENV / "lib" / "python3*" / "site-packages" / "bpy" / "*" / "scripts" / "addons_core"
                              / "bl_pkg" / "cli" / "blender_ext.py"))
        if not found:
            raise SystemExit("[build] blender_ext.py not found in the bpy wheel (pip install bpy==5.0.1)")
        return Path(found[0])

    tool = blender_ext()
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{manifest['id']}-{manifest['version']}.zip"
    with tempfile.TemporaryDirectory(prefix=".addon-build-", dir=out_dir) as tmp:
        stage = Path(tmp) / "stage"
        shutil.copytree(source, stage, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        (stage / "vendor" / "mdd_core").mkdir(parents=True)
        (stage / "vendor" / "mdd_core" / "export").mkdir()
        # numpy only: the skeleton, the request types and their checks, the BVH writer, and the mocap package
        # (its humanoid matcher and mapping files serve the bone map); the model never runs here
        for name in ("__init__.py", "skeleton.py", "errors.py", "validation.py", "request.py", "edit_plan.py",
                     "resources.py", "rotation.py", "io.py", "export/__init__.py", "export/joint_rotations.py",
                     "export/bvh.py"):
            shutil.copy2(ROOT / "mdd_core" / name, stage / "vendor" / "mdd_core" / name)
        shutil.copytree(ROOT / "mdd_core" / "mocap", stage / "vendor" / "mdd_core" / "mocap",
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "fuzz.py", "check.py"))
        shutil.copytree(ROOT / "assets" / "skeleton", stage / "vendor" / "assets" / "skeleton")
        built = Path(tmp) / target.name
        run([sys.executable, str(tool), "build", "--source-dir", str(stage), "--output-filepath", str(built)])
        run([sys.executable, str(tool), "validate", str(built)])
        with zipfile.ZipFile(built) as zf:  # the layout both install paths rely on
            names = set(zf.namelist())
            init = zf.read("__init__.py").decode("utf-8") if "__init__.py" in names else ""
        needed = {"blender_manifest.toml", "__init__.py", "vendor/mdd_core/skeleton.py", "vendor/mdd_core/resources.py"}
        if not needed <= names or "bl_info = {" not in init or any("__pycache__" in n for n in names):
            raise SystemExit(f"[build] {built.name}: unexpected layout (missing {sorted(needed - names)} or bl_info)")
        os.replace(built, target)
    log(f"wrote {target}")
    return 0


def build_wheel(python: Path, out_dir: Path) -> Path:
    """``pip wheel`` of the project with the build environment's setuptools; returns the wheel's path."""
    import tempfile

    out_dir.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(ROOT / "build", ignore_errors=True)  # setuptools reuses build/lib: no stale file may ship
    with tempfile.TemporaryDirectory(prefix=".wheel-build-", dir=out_dir) as tmp:
        run([str(python), "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", tmp, str(ROOT)])
        [built] = Path(tmp).glob("mdd_motion-*.whl")
        target = out_dir / built.name
        os.replace(built, target)
    shutil.rmtree(ROOT / "build", ignore_errors=True)
    return target


def check_wheel(wheel: Path, python: Path) -> None:
    """Install ``wheel`` into a fresh venv in the system's temporary folder and run tests/wheel/check_installed.py
    there, in isolated mode from a folder outside the checkout; raises SystemExit on failure."""
    import tempfile
    import time

    with tempfile.TemporaryDirectory(prefix="mdd-wheel-check-") as tmp:
        venv, work = Path(tmp) / "venv", Path(tmp) / "work"
        work.mkdir()
        start = time.perf_counter()
        run([str(python), "-m", "venv", "--without-pip", str(venv)])
        # The build environment's pip installs into the new venv (no ensurepip); --no-compile: byte-compiling
        # torch and transformers would triple the install time. torch pinned: its CPU wheel is local.
        run([str(python), "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "-q",
             "--disable-pip-version-check", "--no-compile", str(wheel), TORCH_SPEC])
        log(f"fresh venv with the wheel installed in {time.perf_counter() - start:.0f} s")
        script = work / "check_installed.py"
        shutil.copy2(ROOT / "tests" / "wheel" / "check_installed.py", script)
        env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON") and k != "VIRTUAL_ENV"}
        env.update(HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1", TQDM_DISABLE="1")
        code = subprocess.run([str(venv / "bin" / "python"), "-I", str(script), str(ROOT / "README.md"), str(work)],
                              cwd=work, env=env).returncode
        if code != 0:
            raise SystemExit(f"[build] {wheel.name}: the installed package failed a check (see above)")
        log(f"{wheel.name} works installed outside the checkout ({time.perf_counter() - start:.0f} s in all)")


def cmd_wheel(args: list[str]) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="build.py wheel", description="build the wheel (and check it installed)")
    parser.add_argument("--out", type=Path, default=ROOT / "dist", help="output folder (default: dist/)")
    parser.add_argument("--check", action="store_true", help="install it into a fresh venv and run it there")
    parser.add_argument("--python", type=Path, default=None,
                        help="the build environment's Python (default: .venv/bin/python, made when missing)")
    opts = parser.parse_args(args)
    python = opts.python if opts.python is not None else ensure_venv()
    wheel = build_wheel(python, opts.out.resolve())
    log(f"wrote {wheel} ({wheel.stat().st_size / 2**20:.1f} MiB)")
    if opts.check:
        check_wheel(wheel, python)
    return 0


COMMANDS = {
    "setup": cmd_setup,
    "test": cmd_test,
    "demo": cmd_demo,
    "lint": cmd_lint,
    "addon": cmd_addon,
    "wheel": cmd_wheel,
    "corpus": cmd_corpus,
}


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"build.py: unknown command {command!r}; expected one of {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    return COMMANDS[command](rest)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
