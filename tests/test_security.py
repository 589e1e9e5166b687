"""Security of the default set-up (issue 6, point 5), the parts that need no running rig.

(a) No shell is built from input strings: every ``.py`` under ``rcrid_nodes/`` and
    ``sim_plant/`` is scanned with ``ast`` for ``shell=True``, ``os.system``, ``os.popen``,
    the shell helpers of ``subprocess`` / ``asyncio``, ``eval`` and ``exec``.
(b) Files are written only under the chosen output folders: ``rcrid analyze`` and
    ``rcrid report`` run with the working directory, ``HOME`` and ``TMPDIR`` set to empty
    temporary folders, and every folder is compared before and after.
(c) Names with path components stay inside their folder: ``rcrid experiment --bag-name``
    and the recorder's ``bag_name`` parameter refuse ``/``, ``..`` and hidden names; the
    default results folder of ``rcrid analyze`` is a plain name under ``results/``.
The DDS part of point 5 (traffic stays on 127.0.0.1 while the rig runs) is in the rig tests.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import simulated_record

from rcrid_nodes.bag import write_record
from rcrid_nodes.plan import plan_from_dict

REPO = Path(__file__).resolve().parents[1]
RCRID = str(Path(sys.executable).parent / "rcrid")
PACKAGES = (REPO / "rcrid_nodes", REPO / "sim_plant")

# ------------------------------------------------------------------------- (a) no shell

#: Calls that hand a string to a shell (module.attr or bare name).
SHELL_CALLS = {
    ("os", "system"), ("os", "popen"), ("os", "execlp"), ("os", "spawnlp"),
    ("subprocess", "getoutput"), ("subprocess", "getstatusoutput"),
    ("asyncio", "create_subprocess_shell"),
}
EVAL_NAMES = {"eval", "exec"}


def _call_name(func: ast.expr) -> tuple[str, str] | str | None:
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name):
        return (func.value.id, func.attr)
    return None


def shell_uses(path: Path) -> list[str]:
    """``file:line: what`` for every shell / eval construct in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    imported: dict[str, tuple[str, str]] = {}  # from os import system as run -> run
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module in {m for m, _ in SHELL_CALLS}:
            for alias in node.names:
                if (node.module, alias.name) in SHELL_CALLS:
                    imported[alias.asname or alias.name] = (node.module, alias.name)
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        name = _call_name(node.func)
        where = f"{path.relative_to(REPO)}:{node.lineno}"
        if name in EVAL_NAMES:
            found.append(f"{where}: {name}()")
        elif name in SHELL_CALLS or name in imported:
            mod, attr = name if isinstance(name, tuple) else imported[name]
            found.append(f"{where}: {mod}.{attr}()")
        for kw in node.keywords:
            if kw.arg == "shell" and not (isinstance(kw.value, ast.Constant) and kw.value.value is False):
                found.append(f"{where}: shell={ast.unparse(kw.value)}")
    return found


def python_files() -> list[Path]:
    return sorted(f for pkg in PACKAGES for f in pkg.rglob("*.py") if "build" not in f.parts)


def test_no_shell_and_no_eval_in_the_packages() -> None:
    files = python_files()
    assert len(files) > 20, files  # the scan really sees the packages
    found = [hit for f in files for hit in shell_uses(f)]
    assert not found, "shell / eval constructs:\n" + "\n".join(found)


def test_the_scan_finds_what_it_looks_for(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    bad = tmp_path / "bad.py"
    bad.write_text("import os, subprocess\nfrom os import system as run\n"
                   "os.system('ls ' + x)\nsubprocess.run(cmd, shell=True)\nrun(x)\n"
                   "eval(s)\nexec(s)\nos.popen(s)\nsubprocess.run(['ls'], shell=False)\n")
    hits = shell_uses(bad)
    assert [h.split(":")[1] for h in hits] == ["3", "4", "5", "6", "7", "8"], hits


# ------------------------------------------------------------- (b) where files are written

PLAN = {
    "name": "sec", "sample_time": 0.0004, "period_samples": 250,
    "experiments": [
        {"name": f"id_{ch}", "purpose": "identification", "condition": "nominal", "excite": [ch],
         "grid": {"type": "all", "f_min": 10.0, "f_max": 1000.0}, "amplitude": {"type": "flat", "rms": 2.0},
         "periods": 2, "transient_periods": 1, "seed": 1}
        for ch in ("r1_x", "r1_y")
    ] + [
        {"name": f"val_{ch}", "purpose": "validation", "condition": "x_far", "excite": [ch],
         "period_samples": 500, "grid": {"type": "odd", "f_min": 5.0, "f_max": 1000.0},
         "amplitude": {"type": "flat", "rms": 2.0}, "periods": 2, "transient_periods": 1, "seed": 2}
        for ch in ("r1_x", "r1_y")
    ],
}
FAST = {"n_starts": 1, "lawson_iterations": 0, "n_bound_frequencies": 50}
#: matplotlib's per-user font cache (and its empty config folder), created under HOME on the
#: first plot; a cache of the plotting library, not an rcrid output.
TOOL_CACHES = ("home/.cache/matplotlib", "home/.config/matplotlib", "home/.cache/fontconfig")


def stray_writes(before: dict, after: dict) -> list[str]:
    """Changes other than the plotting library's caches under HOME."""
    return [c for c in changed(before, after)
            if not c.startswith(TOOL_CACHES) and c not in ("home/.cache", "home/.config")]


def write_bag(bag_dir: Path) -> Path:
    return write_record(bag_dir, simulated_record(plan_from_dict(PLAN)))


def snapshot(roots: dict[str, Path]) -> dict[str, tuple[int, int]]:
    """``label/relative path -> (size, mtime_ns)`` of every file and folder (no __pycache__)."""
    out = {}
    for label, root in roots.items():
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames[:] = [d for d in dirnames if d != "__pycache__"]
            for name in [*dirnames, *filenames]:
                p = Path(dirpath) / name
                st = p.stat()
                out[f"{label}/{p.relative_to(root)}"] = (st.st_size, st.st_mtime_ns)
    return out


def changed(before: dict, after: dict) -> list[str]:
    return sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory) -> dict[str, Path]:
    """A bag and config in ``inputs/``, empty ``cwd``, ``home`` and ``tmp``; ``out`` unused yet."""
    root = tmp_path_factory.mktemp("sandbox")
    dirs = {name: root / name for name in ("inputs", "cwd", "home", "tmp")}
    for d in dirs.values():
        d.mkdir()
    write_bag(dirs["inputs"] / "run1")
    (dirs["inputs"] / "fast.yaml").write_text(yaml.safe_dump(FAST))
    dirs["root"] = root
    return dirs


def run_confined(sandbox: dict[str, Path], argv: list[str]) -> subprocess.CompletedProcess:
    env = dict(os.environ, HOME=str(sandbox["home"]), TMPDIR=str(sandbox["tmp"]))
    for var in ("XDG_CACHE_HOME", "XDG_CONFIG_HOME", "MPLCONFIGDIR"):
        env.pop(var, None)
    return subprocess.run(argv, cwd=sandbox["cwd"], env=env, capture_output=True, text=True, timeout=300)


def test_analyze_and_report_write_only_into_the_output_folders(sandbox) -> None:
    out = sandbox["root"] / "out"
    roots = {k: sandbox[k] for k in ("inputs", "cwd", "home", "tmp")}
    before = snapshot(roots)
    proc = run_confined(sandbox, [RCRID, "analyze", str(sandbox["inputs"] / "run1"), "-o", str(out),
                                  "--config", str(sandbox["inputs"] / "fast.yaml")])
    assert proc.returncode == 0, proc.stderr
    written = sorted(p.name for p in out.iterdir())
    assert "results.json" in written and any(n.endswith(".png") for n in written), written
    after = snapshot(roots)
    stray = stray_writes(before, after)
    assert not stray, f"rcrid analyze wrote outside {out}: {stray}"

    # report: plots into the results folder itself, or into --output
    out2 = sandbox["root"] / "out2"
    before = snapshot(roots)
    for argv in ([RCRID, "report", str(out)], [RCRID, "report", str(out), "-o", str(out2)]):
        proc = run_confined(sandbox, argv)
        assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out2.iterdir()) == sorted(n for n in written if n.endswith(".png"))
    stray = stray_writes(before, snapshot(roots))
    assert not stray, f"rcrid report wrote outside {out} / {out2}: {stray}"


def test_default_results_folder_is_a_plain_name_under_results(sandbox) -> None:
    """Without -o the folder is cwd/results/<last component of the bag path>."""
    roots = {k: sandbox[k] for k in ("inputs", "home", "tmp")}
    before = snapshot(roots)
    cwd = sandbox["cwd"]
    mcap = sandbox["inputs"] / "run1" / "run1_0.mcap"
    # a bag path full of '..' and a trailing '/': the name is still just the bag's own
    winding = os.path.relpath(sandbox["inputs"], cwd) + "/../inputs/run1/"
    for bag, name in ((winding, "run1"), (str(mcap), "run1_0.mcap")):
        proc = run_confined(sandbox, [RCRID, "analyze", bag, "--no-plots", "-q",
                                      "--config", str(sandbox["inputs"] / "fast.yaml")])
        assert proc.returncode == 0, proc.stderr
        assert (cwd / "results" / name / "results.json").is_file(), sorted(cwd.rglob("*"))
    assert sorted(p.name for p in (cwd / "results").iterdir()) == ["run1", "run1_0.mcap"]
    stray = stray_writes(before, snapshot(roots))
    assert not stray, stray


# ----------------------------------------------------------------- (c) names with paths


@pytest.mark.parametrize("name", ["../evil", "a/b", ".hidden", "/abs"])
def test_experiment_refuses_bag_names_with_path_components(tmp_path: Path, name: str) -> None:
    out = tmp_path / "bags"
    proc = subprocess.run([RCRID, "experiment", "--bag-name", name, "--output-dir", str(out)],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert f"--bag-name {name!r} must be a plain directory name" in proc.stderr
    assert sorted(tmp_path.rglob("*")) == [], sorted(tmp_path.rglob("*"))


def test_recorder_refuses_bag_names_with_path_components(tmp_path: Path) -> None:
    from rcrid_nodes.nodes.recorder_node import bag_directory
    from rcrid_nodes.rawio import ConfigError

    for name in ("../evil", "a/b", "..", ".", ".hidden", "a\\b", "/abs"):
        with pytest.raises(ConfigError, match=r"parameter 'bag_name' = .* must be a plain directory name"):
            bag_directory(str(tmp_path), name)
    assert bag_directory(str(tmp_path), "run_1") == tmp_path / "run_1"
    assert bag_directory(str(tmp_path), "").parent == tmp_path  # timestamped default
    assert sorted(tmp_path.iterdir()) == []  # checking a name creates nothing
