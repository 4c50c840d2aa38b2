"""Non-Python and other hosts for the exported FMUs of tests/test_fmus_hosts.py.

* :func:`build_c_host` compiles ``host.c`` (next to this file) with gcc: a tiny FMI 2/3
  co-simulation host that dlopen()s the FMU binary RTLD_LOCAL in a process without libpython;
* :func:`run_c_host` extracts an FMU, runs the host on it in a clean environment (no PYTHONPATH,
  PYTHONHOME, LD_PRELOAD) and returns (rows per repeat, completed process);
* :func:`run_libcosim` runs an FMU (alone, constant start values) in libcosimpy (libcosim);
* :func:`run_fmpy` runs it in FMPy with the same fixed step.
"""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent


def build_c_host(out_dir: Path) -> Path:
    cc = shutil.which("gcc") or shutil.which("cc")
    exe = Path(out_dir) / "mc_fmu_host"
    subprocess.run([cc, "-O2", "-std=gnu11", "-o", str(exe), str(HERE / "host.c"), "-ldl"], check=True,
                   capture_output=True, text=True)
    return exe


def describe(fmu):
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    cs = md.coSimulation
    token = md.guid if md.fmiVersion.startswith("2") else md.instantiationToken
    return md, vrs, cs.modelIdentifier, token


def extract(fmu, dest: Path) -> Path:
    dest = Path(dest)
    if dest.exists():
        shutil.rmtree(dest)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(dest)
    return dest


def run_c_host(host: Path, fmu, work: Path, stop: float, step: float, outputs, starts=None, repeats=2):
    """Rows ``(t, outputs...)`` of each repeat (list of arrays) and the completed process."""
    md, vrs, mid, token = describe(fmu)
    d = extract(fmu, work)
    fmi3 = md.fmiVersion.startswith("3")
    plat = "x86_64-linux" if fmi3 else "linux64"
    binary = d / "binaries" / plat / f"{mid}.so"
    res = (str(d / "resources") + "/") if fmi3 else (d / "resources").as_uri()
    args = [str(host), "fmi3" if fmi3 else "fmi2", str(binary), res, token, repr(stop), repr(step), str(repeats)]
    for name, value in (starts or {}).items():
        args += ["set", str(vrs[name]), repr(float(value))]
    for name in outputs:
        args += ["get", str(vrs[name])]
    env = {"PATH": "/usr/bin:/bin", "HOME": str(work)}
    p = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120)
    rows: dict[int, list] = {}
    for line in p.stdout.splitlines()[1:]:
        parts = line.split(",")
        rows.setdefault(int(parts[0]), []).append([float(x) for x in parts[1:]])
    return [np.array(rows[k]) for k in sorted(rows)], p


def run_libcosim(fmu, stop: float, step: float, outputs, starts=None, name="m"):
    """(time, {output: values}) of the FMU run alone in libcosim with a fixed step (ns)."""
    from libcosimpy.CosimEnums import CosimExecutionState  # noqa: F401 - fails loudly if absent
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    md, vrs, _, _ = describe(fmu)
    if not md.fmiVersion.startswith(("1", "2")):
        # libcosim loads FMI 1/2 only; libcosimpy 0.0.6 passes the failed slave on and crashes
        raise ValueError(f"libcosim cannot load FMI {md.fmiVersion} FMUs")
    step_ns = int(round(step * 1e9))
    n = int(round(stop / step))
    ex = CosimExecution.from_step_size(step_ns)
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmu), instance_name=name))
    assert idx >= 0, "libcosim could not load the FMU"
    for k, v in (starts or {}).items():
        ex.real_initial_value(idx, vrs[k], float(v))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    refs = [vrs[o] for o in outputs]
    out = []
    ex.step(1)          # libcosim initializes the slaves in its first step, then steps once
    out.append(obs.last_real_values(idx, refs))
    for _ in range(n - 1):
        ex.step(1)
        out.append(obs.last_real_values(idx, refs))
    arr = np.array(out)
    t = step * np.arange(1, n + 1)
    return t, {o: arr[:, i] for i, o in enumerate(outputs)}


def run_fmpy(fmu, stop: float, step: float, outputs, starts=None):
    import fmpy
    r = fmpy.simulate_fmu(str(fmu), stop_time=stop, step_size=step, output_interval=step, fmi_type="CoSimulation",
                          start_values=dict(starts or {}), output=list(outputs))
    return r["time"], {o: np.asarray(r[o]) for o in outputs}


def libcosimc_path() -> Path:
    """libcosim's C library inside the libcosimpy wheel."""
    import libcosimpy
    return Path(libcosimpy.__file__).parent / "libcosimc" / "libcosimc.so"


def build_cosim_host(out_dir: Path) -> Path:
    cc = shutil.which("gcc") or shutil.which("cc")
    exe = Path(out_dir) / "mc_cosim_host"
    subprocess.run([cc, "-O2", "-std=gnu11", "-o", str(exe), str(HERE / "cosim_host.c"), "-ldl"], check=True,
                   capture_output=True, text=True)
    return exe


def run_cosim_host(host: Path, fmu, work: Path, stop: float, step: float, outputs, starts=None):
    """libcosim (C API) running ``fmu`` alone in a process without Python: rows (t, outputs...)."""
    _, vrs, _, _ = describe(fmu)
    args = [str(host), str(libcosimc_path()), str(fmu), repr(stop), repr(step)]
    for name, value in (starts or {}).items():
        args += ["set", str(vrs[name]), repr(float(value))]
    for name in outputs:
        args += ["get", str(vrs[name])]
    Path(work).mkdir(parents=True, exist_ok=True)
    p = subprocess.run(args, capture_output=True, text=True, env={"PATH": "/usr/bin:/bin", "HOME": str(work)},
                       cwd=str(work), timeout=120)
    # libcosim logs to stdout too ("[date] [thread] [error] ..."): the rows are the numeric lines
    rows = [[float(x) for x in line.split(",")] for line in p.stdout.splitlines()[1:] if line[:1].isdigit()]
    return np.array(rows), p
