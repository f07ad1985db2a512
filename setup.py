"""Everything is declared in pyproject.toml; this file only adds one build step: install
``elast_gym_hook.pth`` at the top of site-packages (beside ``elast_gym_hook.py``), so that
``gymnasium.make("elast/...")`` works without importing ``envs`` first (elast_gym_hook.py
says how). Works for regular and editable (``pip install -e``) installs."""

import os

from setuptools import setup
from setuptools.command.build_py import build_py

PTH = "elast_gym_hook.pth"


class BuildPyWithPth(build_py):
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            # editable wheels take their files from the install root, not build_lib
            target = self.get_finalized_command("install").install_lib
        else:
            target = self.build_lib
        self.copy_file(PTH, os.path.join(target, PTH), preserve_mode=False)

    def get_outputs(self, include_bytecode=1):
        return [*super().get_outputs(include_bytecode), os.path.join(self.build_lib, PTH)]


setup(cmdclass={"build_py": BuildPyWithPth})
