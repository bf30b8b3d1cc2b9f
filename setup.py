"""Stamps the git commit into the installed package (tbuffer/_commit.txt), so reports made
by an installed tbuffer name the commit it was built from. Everything else is pyproject.toml."""
import subprocess
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class build_py_with_commit(build_py):
    def run(self):
        super().run()
        try:
            out = subprocess.run(["git", "rev-parse", "--short", "HEAD"],
                                 cwd=Path(__file__).parent, capture_output=True, text=True,
                                 timeout=10)
            commit = out.stdout.strip() if out.returncode == 0 else ""
        except (OSError, subprocess.SubprocessError):
            commit = ""
        target = Path(self.build_lib) / "tbuffer" / "_commit.txt"
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text((commit or "unknown") + "\n")


setup(cmdclass={"build_py": build_py_with_commit})
