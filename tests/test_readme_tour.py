"""README's five-minute tour, run as it stands against a real ``bodycomp serve``: the block
between its ``tour`` markers, in bash, with the server's URL as ``BASE``."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

from tests.reliability.harness import Server, bodycomp_command

README = Path(__file__).resolve().parents[1] / "README.md"


def tour_script() -> str:
    text = README.read_text()
    block = re.search(r"<!-- tour: start -->\n```bash\n(.*?)```\n<!-- tour: end -->", text, re.S)
    assert block is not None, "README has no tour block"
    return block.group(1)


def test_the_readme_tour_runs_as_written(tmp_path: Path) -> None:
    # the tour calls .venv/bin/bodycomp from the checkout: here, the one the tests run
    (tmp_path / ".venv/bin").mkdir(parents=True)
    (tmp_path / ".venv/bin/bodycomp").symlink_to(bodycomp_command())
    database_url = f"sqlite:///{tmp_path / 'tour.db'}"
    with Server(database_url, tmp_path) as server:
        env = {k: v for k, v in os.environ.items() if not k.startswith("APP_")}
        env.update(BASE=server.base_url, DATABASE_URL=database_url)
        result = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", tour_script()],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    assert result.returncode == 0, result.stderr + result.stdout
    out = result.stdout
    assert '"method":"dxa"' in out.replace(" ", "")
    assert '"status":' in out
    assert '"active_bounds":' in out
    assert '"weight_kg":[' in out  # the forecast's daily trajectory
    assert "weight_low_kg" in out  # the CSV's header: estimates with their intervals
    assert '"resourceType":"Bundle"' in out.replace(" ", "")
    assert out.rstrip().splitlines()[-1].count(",") > 5  # the CSV's last row
