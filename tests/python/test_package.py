"""kestrel_tools is one package a user installs (issue 19, item 2): every module imports without
pytest or the suite's conftest; its import graph has no circle; no Python file of the repository
edits the interpreter's module search path; each dependency is declared and pinned; the console
entry points answer; the binaries are found by the documented rule and a missing one is one line.
A fresh venv's `pip install -e .` flying the square is test_readme.py's (the README's own lines)."""

import ast
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import kestrel_tools
from kestrel_tools import binaries

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "python" / "kestrel_tools"
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SKIP_DIRS = {".venv", "target", ".git", "__pycache__", "runs", "results"}


def modules():
    """{dotted name: path} of every module of the package (__main__ modules too: they are read,
    never imported here, since importing one runs its command)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def imports_of(name, path):
    """The modules `name` (at `path`) imports, anywhere in it (functions too), as dotted names;
    `from X import y` counts as X.y when that is a module, else as X."""
    mods = modules()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                origin = ".".join(base + ([node.module] if node.module else []))
            else:
                origin = node.module
            for a in node.names:
                sub = f"{origin}.{a.name}"
                found.add(sub if sub in mods else origin)
    return found


def test_the_package_is_this_checkouts():
    assert Path(kestrel_tools.__path__[0]).resolve() == PACKAGE.resolve(), (
        f"kestrel_tools comes from {kestrel_tools.__path__[0]}, not this checkout: pip install -e {ROOT}")


def test_every_module_imports_without_pytest_or_conftest():
    names = [n for n in modules() if not n.endswith("__main__")]
    code = ("import importlib, sys\n"
            f"for name in {names!r}:\n"
            "    importlib.import_module(name)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('pytest', '_pytest', 'conftest')))\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd="/", env=env)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]", f"the package pulls in the test suite's modules: {run.stdout}"
    for name, path in modules().items():
        pulled = {m for m in imports_of(name, path) if m.split(".")[0] in ("pytest", "_pytest", "conftest")}
        assert not pulled, f"{name} imports {pulled}"


def test_the_package_import_graph_has_no_circle():
    mods = modules()
    graph = {n: sorted(m for m in imports_of(n, p) if m in mods and m != n) for n, p in mods.items()}
    state = {}  # name -> "open" while on the path, "done" after

    def visit(n, path):
        state[n] = "open"
        for m in graph[n]:
            if state.get(m) == "open":
                cycle = path[path.index(m):] + [m]
                raise AssertionError("import circle: " + " -> ".join(cycle))
            if m not in state:
                visit(m, path + [m])
        state[n] = "done"

    for n in graph:
        if n not in state:
            visit(n, [n])
    # the rooms' order: the harness knows nothing of the runner, the runner nothing of the evaluation
    for low, high in (("kestrel_tools.harness", "kestrel_tools.mission"), ("kestrel_tools.harness", "kestrel_tools.evaluation"),
                      ("kestrel_tools.mission", "kestrel_tools.evaluation"), ("kestrel_tools.mission", "kestrel_tools.bench"),
                      ("kestrel_tools.evaluation", "kestrel_tools.bench")):
        for n, deps in graph.items():
            if n == low or n.startswith(low + "."):
                assert not [d for d in deps if d == high or d.startswith(high + ".")], (n, deps)


SEARCH_PATH_EDIT = re.compile(r"\bsys\s*\.\s*path\s*(\.\s*(insert|append|extend|remove)\s*\(|\[|\+?=[^=])"
                              r"|\bsite\s*\.\s*addsitedir\s*\(")


def test_no_python_file_edits_the_module_search_path():
    edits = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if SKIP_DIRS & set(rel.parts[:-1]):
            continue
        for k, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if SEARCH_PATH_EDIT.search(line):
                edits.append(f"{rel}:{k}: {line.strip()}")
    assert not edits, "import the package instead:\n" + "\n".join(edits)


def pins():
    """{normalised name: version} of tests/python/requirements.txt."""
    out = {}
    for line in (ROOT / "tests" / "python" / "requirements.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            out[re.sub(r"[-_.]+", "-", name).lower()] = version
    return out


def test_every_dependency_is_declared_and_pinned():
    """tools/test-all.sh installs the package with --no-deps after requirements.txt: that holds
    only while every dependency is pinned there, and every third-party import is declared."""
    declared = {re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9_.-]+", d).group(0)).lower()
                for d in PYPROJECT["project"]["dependencies"]}
    pinned = pins()
    assert declared <= set(pinned), f"not pinned in tests/python/requirements.txt: {sorted(declared - set(pinned))}"
    third_party = set()
    for name, path in modules().items():
        for m in imports_of(name, path):
            top = m.split(".")[0]
            if top != "kestrel_tools" and top not in sys.stdlib_module_names:
                third_party.add(top)
    assert third_party <= declared, f"imported but not in pyproject.toml's dependencies: {sorted(third_party - declared)}"


def test_the_entry_points_answer_help():
    scripts = PYPROJECT["project"]["scripts"]
    assert {"kestrel-mission", "kestrel-evaluate", "kestrel-bench"} <= set(scripts)
    bin_dir = Path(sys.executable).parent
    for name in scripts:
        exe = bin_dir / name
        assert exe.exists(), f"{exe} missing: pip install -e {ROOT}"
        run = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0 and "usage" in (run.stdout + run.stderr).lower(), (name, run.stdout, run.stderr)
    for bench in ("sitl", "evaluation", "gcs-flood"):
        run = subprocess.run([str(bin_dir / "kestrel-bench"), bench, "--help"], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0 and f"kestrel-bench {bench}" in run.stdout, (bench, run.stdout, run.stderr)
    for module in ("kestrel_tools.mission", "kestrel_tools.evaluation", "kestrel_tools.bench"):
        run = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, (module, run.stderr)


def fake_binary(folder, name):
    path = Path(folder) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#!/bin/sh\nexit 0\n")
    path.chmod(0o755)
    return path


def test_the_binaries_are_found_by_the_rule(tmp_path, monkeypatch):
    env_dir, checkout, on_path = tmp_path / "env", tmp_path / "checkout", tmp_path / "path"
    for d in (env_dir, checkout / "target" / "release", on_path):
        fake_binary(d, "kestrel")
    monkeypatch.setattr(binaries, "checkout", lambda: checkout)
    monkeypatch.setenv("PATH", f"{on_path}{os.pathsep}{os.environ.get('PATH', '')}")
    # 1. KESTREL_BIN_DIR, and only there when set
    monkeypatch.setenv("KESTREL_BIN_DIR", str(env_dir))
    assert binaries.find("kestrel") == env_dir / "kestrel"
    with pytest.raises(binaries.BinaryNotFound) as e:
        binaries.find("firmware-sim")
    assert "KESTREL_BIN_DIR" in str(e.value) and "\n" not in str(e.value)
    # 2. the checkout's target/release
    monkeypatch.delenv("KESTREL_BIN_DIR")
    assert binaries.find("kestrel") == checkout / "target" / "release" / "kestrel"
    # 3. PATH
    monkeypatch.setattr(binaries, "checkout", lambda: None)
    assert binaries.find("kestrel") == on_path / "kestrel"
    # kestrel sitl needs its plant beside it
    with pytest.raises(binaries.BinaryNotFound, match="firmware-sim not found beside"):
        binaries.sitl()
    fake_binary(on_path, "firmware-sim")
    assert binaries.sitl() == on_path / "kestrel"


def test_a_missing_binary_is_one_line_not_a_traceback(tmp_path):
    env = dict(os.environ, KESTREL_BIN_DIR=str(tmp_path))
    for cmd in (["kestrel-mission", str(ROOT / "tools" / "missions" / "square.plan"), "--own-sitl"],
                ["kestrel-evaluate", "--out", str(tmp_path / "results"), "--scenarios", "S1"],
                ["kestrel-bench", "gcs-flood"]):
        run = subprocess.run([str(Path(sys.executable).parent / cmd[0]), *cmd[1:]], capture_output=True, text=True,
                             timeout=60, env=env, cwd=tmp_path)
        assert run.returncode != 0, cmd
        assert run.stderr.count("\n") == 1 and "Traceback" not in run.stderr, (cmd, run.stderr)
        assert run.stderr.startswith(cmd[0]) and "KESTREL_BIN_DIR" in run.stderr, (cmd, run.stderr)


def test_no_module_of_the_package_holds_more_than_800_lines_of_code():
    """One concern per room, as for the Rust sources (tests/rooms.rs): blank and comment-only
    lines not counted."""
    over = {}
    for path in (ROOT / "python" / "kestrel_tools").rglob("*.py"):
        code = [line for line in path.read_text().splitlines() if line.strip() and not line.strip().startswith("#")]
        if len(code) > 800:
            over[str(path.relative_to(ROOT))] = len(code)
    assert not over, over
