"""The project's namespace and plug-in contract (what `pip install` adds, how plug-ins are found)."""

import importlib.metadata as md
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cosim import registry

REPO = Path(__file__).resolve().parents[1]


def test_installed_top_level_names_are_exactly_the_four_packages():
    top = set(md.distribution("microcosim").read_text("top_level.txt").split())
    assert top == {"cosim", "plants", "fmus", "hw"}
    owned = {name for name, dists in md.packages_distributions().items() if "microcosim" in dists}
    assert owned == {"cosim", "plants", "fmus", "hw"}


def test_cosim_imports_no_package_above_it():
    """cosim (the engine, cosim.ident included) must not name plants, fmus or hw in an import."""
    bad = []
    for path in (REPO / "cosim").rglob("*.py"):
        for i, line in enumerate(path.read_text().splitlines(), 1):
            s = line.strip()
            if s.startswith(("import ", "from ")):
                mod = s.split()[1]
                if mod.split(".")[0] in ("plants", "fmus", "hw"):
                    bad.append(f"{path.relative_to(REPO)}:{i}: {s}")
    assert not bad, "\n".join(bad)


def test_user_modules_named_like_old_packages_break_nothing(tmp_path):
    """A user's own systems.py / ident.py / controllers.py in the working directory is theirs."""
    for name in ("systems", "ident", "controllers", "library"):
        (tmp_path / f"{name}.py").write_text("raise RuntimeError('user module imported by microcosim')\n")
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    out = subprocess.run([sys.executable, "-m", "cosim.cli", "list"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "chevbot_1d" in out.stdout


def test_every_plugin_group_resolves():
    for group in (registry.GROUP_SYSTEMS, registry.GROUP_BLOCKS, registry.GROUP_COMMANDS):
        eps = registry.plugins(group)
        assert eps, group
        for ep in eps:
            registry.load_plugin(ep)            # raises PluginError naming the entry point
    assert "chevbot_1d" in registry.systems()
    assert any(q.startswith("plants.") for q in registry.block_classes())


def test_a_broken_plugin_is_named_not_swallowed(monkeypatch):
    ep = md.EntryPoint(name="broken", value="no_such_module_xyz:add", group=registry.GROUP_SYSTEMS)
    with pytest.raises(registry.PluginError, match="broken.*no_such_module_xyz"):
        registry.load_plugin(ep)


def test_version_is_single_sourced():
    import cosim
    assert cosim.__version__ == md.version("microcosim")
