"""The command line as a new user meets it: bad output paths, a missing OSMesa, eval-wm's defaults."""

from __future__ import annotations

import ctypes.util
import importlib
import io
import os

import pytest
from rich.console import Console
from rich.progress import Progress

from swingrl import cli
from swingrl.sim import render

# command -> the arguments it needs besides --out
REQUIRED = {"eval": ["--methods", "pid", "--levels", "L0"], "train-wm": [], "train": [], "eval-wm": [],
            "plot": ["energy", "--results", "."], "render": [], "reproduce": [], "sweep": [],
            "export": [], "rig serve": [], "rig sim": [], "rig trials": [], "rig replay": ["run.mcap"],
            "rig secure": [], "rig keygen": [], "rig sign": ["--bundle", "b", "--key", "k"], "rig faults": [],
            "cameras board": [], "cameras validate": [], "cameras calibration": [], "rig perceive": [],
            "rig camera-trials": []}
DIR_COMMANDS = [name for name, entry in cli._COMMANDS.items() if entry[4] == "dir"]
FILE_COMMANDS = [name for name, entry in cli._COMMANDS.items() if entry[4] == "file"]
OUT_COMMANDS = DIR_COMMANDS + FILE_COMMANDS  # the others have no --out


@pytest.fixture
def no_work(monkeypatch):
    """Every command's entry function fails the test if reached: the path check must come before any work."""
    for module_name, _, func_name, _, _ in cli._COMMANDS.values():
        monkeypatch.setattr(importlib.import_module(module_name), func_name,
                            lambda cfg: pytest.fail("the command ran despite a bad --out"))


def _one_error_line(capsys, name: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"swingrl {name}: error: --out "), err
    return err[0]


def test_every_command_is_covered():
    assert set(REQUIRED) == set(cli._COMMANDS) and set(DIR_COMMANDS) == {
        "eval", "train-wm", "train", "eval-wm", "reproduce", "sweep", "export", "rig trials", "rig secure",
        "rig keygen", "rig faults", "cameras board", "cameras validate", "rig camera-trials"}


@pytest.mark.parametrize("name", DIR_COMMANDS)
def test_out_that_is_an_existing_file(tmp_path, capsys, no_work, name):
    target = tmp_path / "taken"
    target.write_text("x")
    assert cli.main([name, *REQUIRED[name], "--out", str(target)]) == 2
    assert "is an existing file, not a directory" in _one_error_line(capsys, name)


@pytest.mark.parametrize("name", FILE_COMMANDS)
def test_out_that_is_an_existing_directory(tmp_path, capsys, no_work, name):
    assert cli.main([name, *REQUIRED[name], "--out", str(tmp_path)]) == 2
    assert "is an existing directory, not a file" in _one_error_line(capsys, name)


@pytest.mark.parametrize("name", OUT_COMMANDS)
def test_out_under_a_file(tmp_path, capsys, no_work, name):
    (tmp_path / "file").write_text("x")
    assert cli.main([name, *REQUIRED[name], "--out", str(tmp_path / "file" / "sub" / "out")]) == 2
    assert f"lies under {tmp_path / 'file'}, which is a file" in _one_error_line(capsys, name)


@pytest.mark.parametrize("name", OUT_COMMANDS)
def test_out_in_a_read_only_folder(tmp_path, capsys, no_work, monkeypatch, name):
    folder = tmp_path / "ro"
    folder.mkdir()
    if os.geteuid() == 0:  # root writes anywhere: stand in for the kernel's answer on that folder
        access = os.access
        monkeypatch.setattr(os, "access", lambda p, mode: False if str(p) == str(folder) else access(p, mode))
    else:
        folder.chmod(0o555)
    try:
        assert cli.main([name, *REQUIRED[name], "--out", str(folder / "new" / "out")]) == 2
        assert f"lies in the read-only folder {folder}" in _one_error_line(capsys, name)
    finally:
        folder.chmod(0o755)


def test_check_out_accepts_writable_paths(tmp_path):
    cli.check_out(tmp_path / "a" / "b", "dir")  # made later by the command
    cli.check_out(tmp_path, "dir")  # an existing results directory: resumed
    (tmp_path / "fig.png").write_text("old")
    cli.check_out(tmp_path / "fig.png", "file")  # overwritten
    cli.check_out("relative.mp4", "file")


# ---------------------------------------------------------------------------------------------- render
@pytest.fixture
def no_gl_choice(monkeypatch):
    """MUJOCO_GL unset, and restored after the test whatever the code under test sets (a value left behind would
    reach every eval worker started later in this process)."""
    monkeypatch.setenv("MUJOCO_GL", "")
    monkeypatch.delenv("MUJOCO_GL")


def _without_osmesa(monkeypatch):
    find = ctypes.util.find_library
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None if name == "OSMesa" else find(name))


def test_render_without_osmesa_says_what_to_install(tmp_path, capsys, monkeypatch, no_gl_choice):
    _without_osmesa(monkeypatch)
    import swingrl.sim.env

    monkeypatch.setattr(swingrl.sim.env, "HoistEnv", lambda *a, **k: pytest.fail("simulated without a renderer"))
    out = tmp_path / "ep.mp4"
    assert cli.main(["render", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "OSMesa" in err[0] and "apt-get install libosmesa6" in err[0]
    assert "MUJOCO_GL=osmesa" in err[0]
    assert "MUJOCO_GL" not in os.environ  # nothing asks later processes (eval workers) for a missing library
    assert not out.exists()


def test_render_asks_for_osmesa_only_where_it_exists(monkeypatch, no_gl_choice):
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: "libOSMesa.so.8")
    render.use_offscreen_gl()
    assert os.environ["MUJOCO_GL"] == "osmesa"
    monkeypatch.delenv("MUJOCO_GL")
    _without_osmesa(monkeypatch)
    with pytest.raises(render.MissingLibraryError):
        render.use_offscreen_gl()
    monkeypatch.setenv("MUJOCO_GL", "egl")  # another backend chosen: not ours to check
    render.use_offscreen_gl()
    assert os.environ["MUJOCO_GL"] == "egl"


# ---------------------------------------------------------------------------------------------- eval-wm
def test_eval_wm_needs_episodes(tmp_path, capsys):
    assert cli.main(["eval-wm", "--episodes", "0", "--out", str(tmp_path / "wm")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["swingrl eval-wm: error: --episodes must be >= 1, got 0"]


def test_eval_wm_finds_the_shipped_checkpoint_from_anywhere_and_shows_progress(tmp_path, monkeypatch):
    from swingrl.eval.wm_eval import EvalWMConfig, evaluate
    from swingrl.wm_data import CollectConfig

    monkeypatch.chdir(tmp_path)  # no checkpoints/ here
    progress = Progress(console=Console(file=io.StringIO()))
    results = evaluate(EvalWMConfig(collect=CollectConfig(levels=("L4",), episodes=1, first_episode=0)), progress)
    assert results["checkpoint"] == "shipped (checkpoints/wm_l4)" and results["episodes"] == 1
    tasks = {t.description: (t.completed, t.total) for t in progress.tasks}
    assert tasks == {"collect L4": (1, 1), "replay world model": (1, 1), "replay hold-last": (1, 1),
                     "replay const. velocity": (1, 1)}


def test_an_out_the_kernel_refuses_late_names_out_in_one_line(tmp_path, capsys):
    """/proc passes the permission check (root writes anywhere) and fails at the first write: one line naming --out."""
    assert cli.main(["eval", "--methods", "pid", "--levels", "L0", "--episodes", "1", "--out", "/proc/swingrl"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("swingrl eval: error: --out /proc/swingrl: cannot write /proc/"), err


def test_a_command_whose_extra_is_missing_says_which(capsys, monkeypatch):
    real = importlib.import_module

    def without_torch(name, *args, **kwargs):
        if name == "swingrl.rl.train":
            raise ModuleNotFoundError("No module named 'torch'", name="torch")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(importlib, "import_module", without_torch)
    assert cli.main(["train", "--out", "runs/x"]) == 2
    assert capsys.readouterr().err.strip() == (
        "swingrl train: error: this command needs torch, which the 'train' extra installs: pip install "
        "'swingrl[train]' (or the README's install, which has every extra)")
    monkeypatch.setattr(importlib, "import_module", lambda name, *a, **k: (_ for _ in ()).throw(
        ModuleNotFoundError("No module named 'numpyy'", name="numpyy")))
    with pytest.raises(ModuleNotFoundError):  # not an extra's module: a real bug, shown as one
        cli.main(["train", "--out", "runs/x"])
