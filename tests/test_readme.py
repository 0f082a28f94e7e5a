"""Every command in README.md runs, so the README cannot rot.

Console blocks (```console, lines starting with "$ ") are run in order, in one scratch folder
that stands where the project root would (a sibling ``shared`` links to the real data, so
``../shared/data/...`` resolves as it does for a reader in the repository). Later commands use
the files earlier ones wrote, as a reader following the tour would. Python blocks run after
them, in the same folder. What the test does not run itself is listed in ``RUN_BY_CI`` with
why: the package installs (``.ci/run`` installs the package into a fresh venv and runs the
README's test command) and the test command itself (this test is part of it).
"""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SHARED = (ROOT / ".." / "shared").resolve()
CI_MARKER = "<!-- ci: test command -->"

# Parts of README commands this test does not run, each with who does.
RUN_BY_CI = {
    "python -m pip install -e .": ".ci/run installs the package into a fresh venv (as part of the test command)",
    "python -m pip install -e '.[test]'": ".ci/run runs the README's test command in a fresh venv",
    "python -m pytest -q": ".ci/run runs the README's test command (this test is one of those tests)",
}


def _blocks(text, language):
    return re.findall(rf"```{language}\n(.*?)```", text, re.S)


def console_commands(text):
    """Each "$ " line of every console block, in order, as a list of &&-separated parts."""
    commands = []
    for block in _blocks(text, "console"):
        for line in block.splitlines():
            if line.startswith("$ "):
                commands.append([part.strip() for part in line[2:].split("&&")])
    return commands


def ci_test_command(text):
    """The command .ci/run extracts: the block right after the marker, joined with &&."""
    m = re.search(rf"{re.escape(CI_MARKER)}\s*```(?:console|sh|bash)?\n(.*?)```", text, re.S)
    assert m, f"README.md has no block after {CI_MARKER}"
    lines = [l[2:] if l.startswith("$ ") else l for l in m.group(1).strip().splitlines()]
    return " && ".join(l for l in lines if l.strip())


def _animkit_command():
    script = Path(sys.executable).with_name("animkit")
    return [str(script)] if script.exists() else [sys.executable, "-m", "animkit_cli.main"]


@pytest.fixture(scope="module")
def readme():
    return README.read_text()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """A folder standing where the project root stands, with ../shared pointing at the data."""
    base = tmp_path_factory.mktemp("readme")
    project = base / "project"
    project.mkdir()
    if SHARED.is_dir():
        (base / "shared").symlink_to(SHARED, target_is_directory=True)
    return project


def test_readme_has_the_two_setup_commands_first_and_ci_runs_the_second(readme):
    commands = console_commands(readme)
    assert len(commands) >= 2
    main_job, tests = commands[0], commands[1]
    assert main_job[0] in RUN_BY_CI and main_job[-1].startswith("animkit demo")
    assert " && ".join(tests) == ci_test_command(readme)
    assert all(part in RUN_BY_CI for part in tests)


def test_every_readme_command_is_run_here_or_by_ci(readme):
    """Only `animkit ...` commands run here; anything else must be listed in RUN_BY_CI."""
    for parts in console_commands(readme):
        for part in parts:
            assert part in RUN_BY_CI or part.startswith("animkit "), (
                f"README command {part!r} is neither an animkit command (run by this test) nor "
                "listed in RUN_BY_CI"
            )


def _needs_data(text):
    return "../shared/" in text


@pytest.fixture(scope="module")
def console_tour(readme, scratch):
    """Run the console commands in order; {command: CompletedProcess}, stopping at a failure."""
    ran = {}
    for parts in console_commands(readme):
        for part in parts:
            if part in RUN_BY_CI or (_needs_data(part) and not SHARED.is_dir()):
                continue
            argv = _animkit_command() + shlex.split(part)[1:]
            done = subprocess.run(argv, cwd=scratch, capture_output=True, text=True, timeout=300)
            ran[part] = done
            if done.returncode != 0:
                return ran
    return ran


def test_readme_console_commands_run_in_order(console_tour):
    assert console_tour, "README has no animkit command to run"
    for part, done in console_tour.items():
        assert done.returncode == 0, f"README command {part!r} failed:\n{done.stdout}\n{done.stderr}"
    if not SHARED.is_dir():
        pytest.skip(f"ran {len(console_tour)} commands; those reading ../shared/data skipped (absent)")


def test_readme_python_blocks_run(readme, scratch, console_tour):
    """The Python tour runs after the console tour, in the same folder (it may use its files)."""
    blocks = _blocks(readme, "python")
    if not blocks:
        pytest.skip("README has no python block")
    for block in blocks:
        if _needs_data(block) and not SHARED.is_dir():
            pytest.skip("a README python block reads ../shared/data, which is absent")
        done = subprocess.run([sys.executable, "-c", block], cwd=scratch, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"README python block failed:\n{block}\n{done.stdout}\n{done.stderr}"
