"""Importing the perception package and its CLI verbs loads nothing heavy (cv2 included)."""

import json
import subprocess
import sys

HEAVY = ("cv2", "scipy", "pydrake", "torch", "pinocchio", "casadi")


def _loaded(code: str) -> list[str]:
    proc = subprocess.run([sys.executable, "-c", f"import json, sys\n{code}\nprint(json.dumps(sorted("
                           f"{{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_package_and_cli_are_light():
    assert _loaded("import tbbf_planner.perception") == []
    assert _loaded("import tbbf_planner.perception.cli as c, argparse\n"
                   "c.register(argparse.ArgumentParser().add_subparsers())") == []
    assert _loaded("from tbbf_planner.perception import Registration") == []
