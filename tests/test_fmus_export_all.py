"""Every physics block class (constructed with its defaults) and every built-in system exports as
a Python-backed FMI 2.0 FMU that FMPy's validator accepts (vector ports flattened to structured
names ``x[1]``, Integer attributes written as integers) and FMPy simulates; for the blocks, FMPy's
results equal the in-process run of the block (the FMU runs the same engine)."""

import inspect
import re

import numpy as np
import pytest

import plants
from cosim import simulate
from cosim.block import Block
from cosim.registry import systems
from cosim.variables import Input, Output, Parameter
from fmus import export_python

fmpy = pytest.importorskip("fmpy")
from fmpy.validation import validate_fmu  # noqa: E402

BLOCKS = sorted((n for n, c in vars(plants).items() if inspect.isclass(c) and issubclass(c, Block)))
STEP, STOP = 1e-4, 2e-4


def _element(res, block_name, fmi_name):
    m = re.fullmatch(r"([\w.]+)(?:\[([\d,]+)\])?", fmi_name)
    arr = res.batched(f"{block_name}.{m.group(1)}")[:, 0]
    if m.group(2):
        arr = arr[(slice(None),) + tuple(int(i) - 1 for i in m.group(2).split(","))]
    return arr


@pytest.mark.parametrize("cls", BLOCKS)
def test_every_block_exports_validates_and_matches(cls, tmp_path):
    block = getattr(plants, cls)()
    path = export_python(block, tmp_path / f"{cls}.fmu", default_experiment={"stop": STOP, "step": STEP})
    assert validate_fmu(str(path)) == []
    ref = fmpy.simulate_fmu(str(path), stop_time=STOP, step_size=STEP, output_interval=STEP)
    # required inputs: the FMU holds their start values (0), so does the in-process run
    bname = getattr(block, "name", None) or cls.lower()
    vals = {f"{bname}.{p}": np.broadcast_to(np.asarray(v.start, v.dtype), v.shape).copy()
            for p, v in block.inputs.items() if v.required}
    res = simulate(block, STOP, step=STEP, values=vals)
    assert len(ref) == len(res.time) == 3
    for name in ref.dtype.names[1:]:
        np.testing.assert_array_equal(ref[name], _element(res, bname, name).astype(ref[name].dtype),
                                      err_msg=f"{cls}.{name}")


def _system(name):
    """The built-in system; the goal controller gets a small fixed network instead of the default
    one (training that takes minutes is not what is tested here)."""
    if name == "serpenbot_goal":
        from plants.controllers.pid_rfl import InverseNet
        from plants.systems.serpenbot_control import serpenbot_goal
        rng = np.random.default_rng(0)
        w = tuple((rng.normal(size=(o, i)) * 0.3, np.zeros(o)) for i, o in ((2, 8), (8, 8), (8, 4)))
        return serpenbot_goal(InverseNet(w, (-1e-4, -0.1), (1e-4, 0.1)))
    return systems()[name].factory()


@pytest.mark.parametrize("name", sorted(systems()))
def test_every_system_exports_and_runs_in_fmpy(name, tmp_path):
    spec = systems()[name]
    path = export_python(_system(name), tmp_path / f"{name}.fmu",
                         default_experiment={"stop": 2 * spec.step, "step": spec.step})
    assert validate_fmu(str(path)) == []
    ref = fmpy.simulate_fmu(str(path), stop_time=2 * spec.step, step_size=spec.step, output_interval=spec.step)
    assert len(ref) == 3 and all(np.all(np.isfinite(ref[k])) for k in ref.dtype.names
                                 if ref[k].dtype.kind == "f")


class Counter(Block):
    """y = k * u over a vector port (module level: the FMU unpickles it by reference)."""
    k = Parameter(2, type="int", min=1, max=9)
    u = Input(np.zeros(3), unit="m", shape=(3,))
    y = Output(unit="m", shape=(3,), depends_on=("u",))

    def output(self, s, t):
        s.y = s.k[:, None] * s.u

    def step(self, s, t, h):
        return None


def test_integer_attributes_and_structured_names(tmp_path):
    path = export_python(Counter(), tmp_path / "c.fmu")
    md = fmpy.read_model_description(str(path))
    k = next(v for v in md.modelVariables if v.name == "k")
    assert (k.type, k.min, k.max, k.start) == ("Integer", "1", "9", "2")
    names = [v.name for v in md.modelVariables]
    assert names[1:] == ["u[1]", "u[2]", "u[3]", "y[1]", "y[2]", "y[3]"]
    ys = [o for o in md.outputs if o.variable.name == "y[2]"][0]
    assert sorted(d.name for d in ys.dependencies) == ["u[1]", "u[2]", "u[3]"]
    inputs = np.array([(0.0, 1.0, 2.0, 3.0)], dtype=[("time", float), ("u[1]", float), ("u[2]", float),
                                                      ("u[3]", float)])
    r = fmpy.simulate_fmu(str(path), stop_time=0.2, step_size=0.1, input=inputs)
    assert list(r[-1])[1:] == [2.0, 4.0, 6.0]


def test_python_fmu_loads_twice_in_one_process(tmp_path):
    """Each FMPy run extracts the FMU afresh; the slave module is imported from that folder."""
    from cosim.library import FirstOrder
    path = export_python(FirstOrder(), tmp_path / "fo.fmu", values={"u": 1.0},
                         default_experiment={"stop": 1.0, "step": 0.1})
    a = fmpy.simulate_fmu(str(path))
    b = fmpy.simulate_fmu(str(path))
    np.testing.assert_array_equal(a["y"], b["y"])
    assert a["y"][-1] == pytest.approx(1 - np.exp(-1.0), rel=1e-2)
