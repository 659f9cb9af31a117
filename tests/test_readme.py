"""The README's first two commands are what CI and users run."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n(.*?)```", text, re.DOTALL)
    assert block, "README must start with a bash block holding the two commands"
    return [line.strip() for line in block.group(1).splitlines() if line.strip()]


def test_readme_starts_with_main_job_and_test_command():
    cmds = readme_commands()
    assert len(cmds) == 2
    assert (ROOT / "README.md").read_text().index("```bash") < 200  # first thing after the title
    assert "pytest" in cmds[1] and "pytest" not in cmds[0]
    assert cmds[0].endswith("ddpp compare formulations/table-3-1.toml")


def test_readme_python_tour_runs():
    """The API tour in the README is executable; auto beats the dissertation's TLS + prefilter
    on the true closed loop, and the paper setting keeps Table 3.1 (d)'s ill-conditioned T."""
    code = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.DOTALL)[0]
    scope: dict = {}
    exec(code, scope)
    from ddpp_opt import Status, metrics

    p, paper, robot = scope["p"], scope["paper"], scope["robot"]
    assert p.status in (Status.OPTIMAL, Status.SUSPECT) and p.verdict is not None
    err = [metrics.pole_error(robot.A[:4, :4], robot.B[:4, :1], q.F, scope["poles"], "optimal")
           for q in (p, paper)]
    assert err[0] < err[1] < 0.1
    assert paper.cond_T > 1e3 > 1e2 > p.cond_T


def test_ci_runs_exactly_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert readme_commands()[1] in [line.strip() for line in ci]
