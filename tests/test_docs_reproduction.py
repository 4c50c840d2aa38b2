"""docs/reproduction.md's generated tables are what the models give today (they cannot go stale).

The fast tables are recomputed here; the slow ones in the slow test below (``pytest -m slow``, which
CI runs after the default suite).
"""

import importlib.util
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _reproduce():
    spec = importlib.util.spec_from_file_location("reproduce", DOCS / "reproduce.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


R = _reproduce()


@pytest.mark.parametrize("name", [n for n, t in R.TABLES.items() if t.fast])
def test_generated_table_is_current(name):
    tables = R.render([name])
    page = R.PAGE.read_text(encoding="utf-8")
    assert R.stale(page, tables) == [], f"run: python docs/reproduce.py --only {name}"


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n, t in R.TABLES.items() if not t.fast])
def test_slow_generated_table_is_current(name):
    """The tables that take more than a few seconds (e.g. afam_other_b0: four Table I grids)."""
    tables = R.render([name])
    page = R.PAGE.read_text(encoding="utf-8")
    assert R.stale(page, tables) == [], f"run: python docs/reproduce.py --only {name}"


def test_stale_page_is_detected_and_rewritten():
    page = R.PAGE.read_text(encoding="utf-8")
    name = "table_vi"
    tables = R.render([name])
    broken = R.apply(page, {name: tables[name].replace("291.07", "291.08")})
    assert R.stale(broken, tables) == [name]
    assert R.stale(R.apply(broken, tables), tables) == []


def test_every_table_has_a_region_on_the_page():
    page = R.PAGE.read_text(encoding="utf-8")
    for name in R.TABLES:
        assert R._pattern(name).search(page), name
