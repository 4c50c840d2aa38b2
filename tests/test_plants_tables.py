"""The seed tables (plants.presets): one source per table, every cell checked against the printed text
(an excerpt kept in tests/data), every SI value against its printed number and unit, and no other
module repeating a table value."""

import ast
import re
from pathlib import Path

import numpy as np
import pytest

from cosim.units import parse, same
from plants.presets import FEA_IRRADIANCE, LASER_RIG, SEED_TABLES, TABLE_II, TABLE_III, TABLE_V, cells

REPO = Path(__file__).resolve().parents[1]
SEED = REPO / "tests" / "data" / "seed_tables.txt"
GREEK = {"ρ": "rho", "τ": "tau", "α": "alpha", "μ": "mu", "θ": "theta", "β": "beta"}
NUMBER = re.compile(r"^[-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?")


def _unit(text: str) -> str:
    """A printed unit (LaTeX or plain) in cosim.units syntax."""
    u = text.replace("$", "")
    u = re.sub(r"\\text\{([^}]*)\}", r"\1", u)
    u = re.sub(r"\^\\circ\s*C", "degC", u)
    u = re.sub(r"\\mu\s*", "u", u).replace("μ", "u").replace("\\cdot", " ")
    u = re.sub(r"\^\{([^}]*)\}", r"^\1", u).replace("°", "deg").replace("(", " ").replace(")", " ")
    u = re.sub(r"\bNs/m\b", "N s/m", u)             # Table III prints the product without a space
    return " ".join(u.split()) or "1"


def _interval(unit: str) -> str:
    """degC inside a compound unit is a temperature interval (as K) -- the only way to compare it."""
    return unit if unit == "degC" else unit.replace("degC", "K")


def _cell(text: str, unit: str = "") -> list[tuple[str, str]]:
    """(number, unit) of a printed cell; a range "a~b unit" gives two cells."""
    text = text.replace("$", "").strip()
    if "~" in text:
        lo, hi = text.split("~")
        u = _unit(NUMBER.sub("", hi.strip()))
        return [(lo.strip(), u), (NUMBER.match(hi.strip()).group(0), u)]
    m = NUMBER.match(text)
    assert m, text
    own = text[m.end():].strip()
    return [(m.group(0), _unit(own) if own else (_unit(unit) if unit else "1"))]


def _symbol(text: str) -> str:
    s = text.replace("$", "").replace("{", "").replace("}", "").replace("\\", "")
    for g, name in GREEK.items():
        s = s.replace(g, name)
    return s


def seed_tables() -> dict[str, list[tuple[str, str, str]]]:
    """Every table of the excerpt: name -> [(symbol or "", number, unit)] in reading order."""
    out, name, header = {}, None, None
    for line in SEED.read_text(encoding="utf-8").splitlines():
        m = re.match(r"TABLE ([IVX]+)\b", line)
        if m:
            name, header = f"Table {m.group(1)}", None
            out[name] = []
            continue
        parts = line.split("\t")
        if name is None or len(parts) < 2:
            continue
        if name in ("Table II", "Table III", "Table V"):           # symbol, description, cell
            out[name] += [(_symbol(parts[0]), n, u) for n, u in _cell(parts[2])]
        elif name == "Table VI":                                  # leg, symbol, description, cell
            out[name] += [(_symbol(parts[1]), n, u) for n, u in _cell(parts[3])]
        elif header is None:                                      # matrix: header row, then rows
            header = [(re.findall(r"\(([^()]*)\)", h) or [""])[-1] for h in parts]
        else:
            for h, c in zip(header[1:], parts[1:]):
                out[name] += [("", n, u) for n, u in _cell(c, h)]
    return out


SEED_TEXT = seed_tables()


def test_the_excerpt_has_every_table_of_this_module():
    assert set(SEED_TEXT) == set(SEED_TABLES)
    assert {k: len(v) for k, v in SEED_TEXT.items()} == {
        "Table II": 15, "Table III": 17, "Table IV": 24, "Table V": 12, "Table VI": 2, "Table VII": 6,
        "Table VIII": 6}


@pytest.mark.parametrize("name", sorted(SEED_TABLES))
def test_every_cell_is_the_printed_cell(name):
    """Same cells, same order: the printed number, the printed unit and (where printed) the symbol."""
    rows, qs = SEED_TEXT[name], cells(SEED_TABLES[name])
    assert len(rows) == len(qs)
    for (sym, number, unit), q in zip(rows, qs):
        assert float(number) == q.printed_number, (name, q.symbol, number, q.printed)
        assert same(_interval(unit), _interval(q.printed_unit)), (name, q.symbol, unit, q.printed)
        if sym:
            assert sym == q.symbol, (name, sym, q.symbol)
        assert q.source == name


@pytest.mark.parametrize("name", sorted(SEED_TABLES))
def test_si_value_is_printed_number_times_unit_factor(name):
    for q in cells(SEED_TABLES[name]) + list(LASER_RIG.values()) + [FEA_IRRADIANCE]:
        u = parse(q.unit)
        assert u.factor == 1.0 and u.offset == 0.0, (q.symbol, q.unit)          # coherent SI
        assert q.value == pytest.approx(q.printed_si(), rel=1e-12, abs=0), (q.symbol, q.value, q.printed)


def test_unit_conversion_is_really_checked():
    """A wrong factor or dimension is caught (the check above can fail)."""
    from dataclasses import replace
    q = TABLE_III["m_1"]                                        # 1.095 ug
    assert q.printed_si() == pytest.approx(1.095e-9, rel=1e-15)
    assert replace(q, printed="1.095 mg").printed_si() == pytest.approx(1.095e-6, rel=1e-15)
    with pytest.raises(ValueError):
        replace(q, printed="1.095 um").printed_si()
    assert TABLE_II["alpha_Si"].printed_si() == 2.6e-6          # degC^-1 as an interval: per K
    assert TABLE_II["alpha_b"].printed_si() == pytest.approx(np.radians(2.86), rel=1e-15)


def test_block_defaults_are_the_table_cells():
    from plants.chevbot import TABLE_III_1D, TABLE_III_2D, ChevBot1D, ChevBot2D
    from plants.eta import ETA, PRESET_RIGHT
    from plants.serpenbot import TABLE_VIII, SerpenBotDynamics
    from plants.solarpede import SolarPede
    from plants.systems.calibration import TABLE_IV
    t3 = {k: q.value for k, q in TABLE_III.items()}
    b1, b2, eta, sb, sp = ChevBot1D(), ChevBot2D(), ETA(), SerpenBotDynamics(), SolarPede()

    def start(block, name):
        return np.asarray(block.variables[name].start).tolist()

    assert start(b1, "m2") == t3["m_2_1d"] and start(b2, "m2") == t3["m_2_2d"]
    assert start(b2, "I") == t3["I"] == 5.0957e-2 * 1e-9 * 1e-12
    assert TABLE_III_1D["k"] == TABLE_III_2D["k"] == t3["k_b"] == start(b1, "k")
    assert start(b2, "th_feet") == [t3["theta_11"], t3["theta_12"]]
    assert start(eta, "m") == TABLE_V["m_left"].value and PRESET_RIGHT["l_o"] == TABLE_V["l_o_right"].value
    for blk in (sb, sp):
        assert start(blk, "mu_s") == t3["mu_s"] and start(blk, "mu_d") == t3["mu_d"]
    assert start(sp, "m_f") == t3["m_1"] and start(sp, "c") == t3["b"]
    assert TABLE_VIII[28]["f_n"] == (1700.0, 600.0) and TABLE_VIII[29]["f_n"] == (2000.0, 700.0)
    assert TABLE_IV[3] == (50, 0.05, (0.44, 0.504), 109.0e-6, 89.86e-6)


def _distinctive(printed_number: str) -> bool:
    """At least three significant digits: a value no module writes by chance (12, 0.4, 1000 are)."""
    digits = printed_number.lstrip("+-").split("e")[0].replace(".", "").strip("0")
    return len(digits) >= 3


def test_no_module_repeats_a_table_value():
    """No numeric literal in the library, examples, benchmarks or docs generator equals a (distinctive)
    table value, as printed or in SI: every block takes it from plants.presets."""
    values = {}
    for name, table in SEED_TABLES.items():
        for q in cells(table):
            if _distinctive(q.printed.split()[0]):
                for v in (abs(float(q.value)), abs(q.printed_number)):
                    values[v] = f"{name} {q.symbol} = {q.printed}"
    known = np.array(sorted(values))
    hits = []
    files = [p for d in ("cosim", "plants", "fmus", "hw", "examples", "benchmarks") for p in (REPO / d).rglob("*.py")]
    files.append(REPO / "docs" / "reproduce.py")
    for path in files:
        rel = path.relative_to(REPO)
        if rel.as_posix() == "plants/presets.py" or rel.parts[:2] == ("plants", "afam"):
            continue                              # the tables themselves; AFAM's Table I is its own
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Constant) and type(node.value) in (int, float) and node.value:
                v = abs(float(node.value))
                i = np.searchsorted(known, v)
                for j in (i - 1, i):
                    if 0 <= j < len(known) and abs(known[j] / v - 1) < 1e-9:
                        hits.append(f"{rel}:{node.lineno}: {node.value!r} is {values[known[j]]}")
    assert not hits, "\n".join(hits)
