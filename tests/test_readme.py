"""The README's Quickstart is the contract CI runs: keep the two in step."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _quickstart_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.+?)\n```", section, flags=re.S)


def test_quickstart_is_two_commands():
    cmds = _quickstart_commands()
    assert len(cmds) == 2
    assert cmds[0].rstrip().endswith("pipeline run --until score")
    assert "pytest" in cmds[1]


def test_ci_runs_the_readme_install_and_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    install, test = _quickstart_commands()[1].split("&& pip install ", 1)[1].split(" && ")
    assert f"pip install {install}" in ci
    assert test in ci
