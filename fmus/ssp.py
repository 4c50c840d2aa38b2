"""SSP 1.0 system structure files: a diagram of FMUs as an ``.ssp`` archive, and back.

``write_ssp(diagram, "sys.ssp")`` writes ``SystemStructure.ssd`` plus one FMU per distinct block
under ``resources/``: an :class:`~fmus.fmu_block.FmuBlock` contributes the FMU it was loaded from
(blocks loaded from one FMU share one resource, several components referencing it), a
:class:`~fmus.symbolic.SymbolicBlock` is exported natively, any other block through pythonfmu.
Components carry connectors (kind, type, unit), parameter values (inline ``ssv:ParameterSet`` in a
``ParameterBinding``); connections carry ``ssc:LinearTransformation`` for scaled connections;
exported diagram ports become system connectors; units go to ``ssd:Units``; the stop time, when
given, to ``ssd:DefaultExperiment``. The written SSD validates against the SSP schema that FMPy
ships (checked by :func:`validate_ssp`, which runs FMPy's own ``read_ssd``).

``read_ssp("sys.ssp")`` checks and extracts the archive safely (:mod:`fmus.safety`), parses the
SSD with defusedxml, validates it with FMPy's reader, and builds a :class:`cosim.Diagram` of
FmuBlocks with the connections, transformations, exported ports and parameter values.
Not supported (clear errors): nested systems, signal dictionaries, parameter mappings, referenced
``.ssv`` files, indexed connections.
"""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from cosim import units as _units
from cosim.diagram import Diagram, DiagramBuilder

from .fmu_block import FmuBlock
from .native import _fmt, export_native
from .pyexport import export_python
from .modeldesc import identifier
from .safety import FmuError, ModelDescriptionError, parse_xml, read_member, safe_extract
from .symbolic import SymbolicBlock

NS = {
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
FMU_TYPE = "application/x-fmu-sharedlibrary"
#: system annotation holding the exported-port bindings when ``write_ssp(..., ports="annotation")``
PORTS_ANNOTATION = "org.microcosim.ssp.ports"
PORTS_NS = "urn:microcosim:ssp-ports:1"


def _tag(v):
    return {"float": "Real", "int": "Integer", "bool": "Boolean"}[v.type]


def _connector(name, var, kind, fmi_name=None):
    unit = f" unit={quoteattr(var.unit)}" if var.type == "float" and var.unit not in ("", "1") else ""
    return (f'          <ssd:Connector name={quoteattr(fmi_name or name)} kind="{kind}">'
            f'<ssc:{_tag(var)}{unit}/></ssd:Connector>')


def _elements(port: str, shape: tuple, index=None) -> list[str]:
    """FMI 2 structured names of the elements of ``port`` (all, or those selected by ``index``,
    a tuple of ints / slices over the port's own axes), as the Python-backed export names them."""
    if not shape:
        return [port]
    sel = np.arange(int(np.prod(shape))).reshape(shape)
    if index is not None:
        sel = sel[index]
    out = []
    for flat in np.ravel(sel):
        ix = np.unravel_index(int(flat), shape)
        out.append(f"{port}[{','.join(str(int(i) + 1) for i in ix)}]")
    return out


def _scalar(v):
    a = np.asarray(v)
    if a.ndim != 0:
        return None
    return a.item()


def write_ssp(diagram: Diagram, path, *, stop_time: float | None = None, fmus: dict | None = None,
              work_dir=None, ports: str = "connections") -> Path:
    """Write ``diagram`` and its FMUs as an SSP archive at ``path``.

    ``fmus`` optionally maps block names to FMU files to use instead of exporting them.
    Per-instance (batched) parameter values cannot be expressed in SSP and raise an error.
    ``ports``: how the diagram's exported ports are bound to the components. ``"connections"``
    (SSP 1.0 as written: connections with the system connector as one end, i.e. no
    ``startElement`` / ``endElement``); ``"annotation"``: the bindings go to a system annotation
    of type :data:`PORTS_ANNOTATION` instead (the system connectors stay), for readers that need
    both ends of every connection to be elements -- libcosim refuses the standard form with "No
    such node (<xmlattr>.startElement)". :func:`read_ssp` reads both.
    """
    if ports not in ("connections", "annotation"):
        raise ValueError(f"ports must be 'connections' or 'annotation', got {ports!r}")
    import tempfile
    if not isinstance(diagram, Diagram):
        raise FmuError(f"write_ssp needs a built Diagram, got {type(diagram).__name__}")
    fmus = dict(fmus or {})
    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="mc_ssp_", dir=work_dir) as tmp:
        tmp = Path(tmp)
        resources: dict[str, Path] = {}        # resource name -> file
        by_hash: dict[str, str] = {}
        comp_res: dict[str, str] = {}
        exported: dict[int, Path] = {}        # one FMU per distinct block object
        for name, block in diagram.blocks.items():
            if id(block) in exported and name not in fmus:
                src = exported[id(block)]
            elif name in fmus:
                src = Path(fmus[name])
            elif isinstance(block, FmuBlock):
                src = Path(block.origin.path)
            elif isinstance(block, SymbolicBlock):
                src = export_native(block, tmp / f"{name}.fmu")
            else:
                src = export_python(block, tmp / f"{name}.fmu")
            exported[id(block)] = src
            h = hashlib.sha256(src.read_bytes()).hexdigest()
            if h not in by_hash:
                res = f"resources/{name}.fmu"
                by_hash[h] = res
                resources[res] = src
            comp_res[name] = by_hash[h]
        units = set()
        lines = ['<?xml version="1.0" encoding="UTF-8"?>',
                 f'<ssd:SystemStructureDescription xmlns:ssc="{NS["ssc"]}" xmlns:ssd="{NS["ssd"]}" '
                 f'xmlns:ssv="{NS["ssv"]}" version="1.0" name={quoteattr(diagram.name)} '
                 f'generationTool="microcosim fmus.ssp">',
                 f'  <ssd:System name={quoteattr(diagram.name)}>']
        sys_conn = []
        for ex in diagram.exported_inputs.values():
            sys_conn += [_connector(el, ex.var, "input") for el in _elements(ex.name, ex.var.shape)]
        for ex in diagram.exported_outputs.values():
            sys_conn += [_connector(el, ex.var, "output") for el in _elements(ex.name, ex.var.shape)]
        if sys_conn:
            lines.append("    <ssd:Connectors>")
            lines += [c[4:] for c in sys_conn]
            lines.append("    </ssd:Connectors>")
        lines.append("    <ssd:Elements>")

        def fmi_name(block, port):
            if isinstance(block, FmuBlock):
                return block.fmi_names.get(port, port)
            return port

        for name, block in diagram.blocks.items():
            lines.append(f'      <ssd:Component name={quoteattr(name)} type="{FMU_TYPE}" '
                         f'source="{comp_res[name]}">')
            if isinstance(block, FmuBlock) and any(v.shape for v in block.variables.values()):
                raise FmuError(f"write_ssp: component {name!r} is an FMI 3 FMU with array variables; "
                               f"unsupported: SSP 1.0 connectors are scalars")
            conns = []
            for kind, group in (("input", block.inputs), ("output", block.outputs), ("parameter", block.parameters)):
                for p, v in group.items():
                    for el in _elements(fmi_name(block, p), v.shape):
                        conns.append(_connector(el, v, kind))
            for v in list(block.inputs.values()) + list(block.outputs.values()) + list(block.parameters.values()):
                if v.type == "float" and v.unit not in ("", "1"):
                    units.add(v.unit)
            if conns:
                lines.append("        <ssd:Connectors>")
                lines += [c[2:] for c in conns]
                lines.append("        </ssd:Connectors>")
            vals = diagram.values.get(name) or {}
            params = []
            for k, val in vals.items():
                var = block.variables[k]
                a = np.asarray(val)
                if a.shape != var.shape and a.ndim != 0:
                    raise FmuError(f"write_ssp: value of {name}.{k} has shape {a.shape} (variable shape "
                                   f"{var.shape}); per-instance values cannot be stored in SSP")
                if var.causality not in ("parameter", "input", "state"):
                    continue
                a = np.broadcast_to(a, var.shape)
                for el, sv in zip(_elements(fmi_name(block, k), var.shape), np.ravel(a).tolist()):
                    if var.type == "float":
                        unit = f" unit={quoteattr(var.unit)}" if var.unit not in ("", "1") else ""
                        body = f'<ssv:Real value="{_fmt(sv)}"{unit}/>'
                    elif var.type in ("int", "uint"):
                        body = f'<ssv:Integer value="{int(sv)}"/>'
                    else:
                        body = f'<ssv:Boolean value="{"true" if sv else "false"}"/>'
                    params.append(f'                <ssv:Parameter name={quoteattr(el)}>{body}</ssv:Parameter>')
            if params:
                lines += ["        <ssd:ParameterBindings>", "          <ssd:ParameterBinding>",
                          "            <ssd:ParameterValues>",
                          f'              <ssv:ParameterSet version="1.0" name={quoteattr(name)}>',
                          "                <ssv:Parameters>"]
                lines += ["  " + p for p in params]
                lines += ["                </ssv:Parameters>", "              </ssv:ParameterSet>",
                          "            </ssd:ParameterValues>", "          </ssd:ParameterBinding>",
                          "        </ssd:ParameterBindings>"]
            lines.append("      </ssd:Component>")
        lines.append("    </ssd:Elements>")
        cl = []
        for c in diagram.connections:
            sb, db = diagram.blocks[c.src.block], diagram.blocks[c.dst.block]
            # vector ports and indexed connections: one connection per element
            srcs = _elements(fmi_name(sb, c.src.port), sb.variables[c.src.port].shape, c.src.index)
            dsts = _elements(fmi_name(db, c.dst.port), db.variables[c.dst.port].shape, c.dst.index)
            if len(srcs) != len(dsts):
                raise FmuError(f"write_ssp: connection {c} joins {len(srcs)} to {len(dsts)} elements")
            for se_, de_ in zip(srcs, dsts):
                attrs = (f'startElement={quoteattr(c.src.block)} startConnector={quoteattr(se_)} '
                         f'endElement={quoteattr(c.dst.block)} endConnector={quoteattr(de_)}')
                if c.explicit or c.scale != 1.0 or c.offset != 0.0:   # an explicit scale=1.0 too
                    cl.append(f'      <ssd:Connection {attrs}><ssc:LinearTransformation factor="{_fmt(c.scale)}" '
                              f'offset="{_fmt(c.offset)}"/></ssd:Connection>')
                else:
                    cl.append(f"      <ssd:Connection {attrs}/>")
        bindings = []                          # (system connector, element, element connector, kind)
        for ex in diagram.exported_inputs.values():
            for t in ex.targets:
                tb = diagram.blocks[t.block]
                for se_, de_ in zip(_elements(ex.name, ex.var.shape),
                                    _elements(fmi_name(tb, t.port), tb.variables[t.port].shape, t.index)):
                    bindings.append((se_, t.block, de_, "input"))
        for ex in diagram.exported_outputs.values():
            sb = diagram.blocks[ex.src.block]
            for se_, de_ in zip(_elements(fmi_name(sb, ex.src.port), sb.variables[ex.src.port].shape, ex.src.index),
                                _elements(ex.name, ex.var.shape)):
                bindings.append((de_, ex.src.block, se_, "output"))
        if ports == "connections":
            for sys_c, el, el_c, kind in bindings:
                if kind == "input":
                    cl.append(f'      <ssd:Connection startConnector={quoteattr(sys_c)} endElement={quoteattr(el)} '
                              f'endConnector={quoteattr(el_c)}/>')
                else:
                    cl.append(f'      <ssd:Connection startElement={quoteattr(el)} '
                              f'startConnector={quoteattr(el_c)} endConnector={quoteattr(sys_c)}/>')
        if cl:
            lines += ["    <ssd:Connections>"] + cl + ["    </ssd:Connections>"]
        if ports == "annotation" and bindings:
            lines += ["    <ssd:Annotations>", f'      <ssc:Annotation type="{PORTS_ANNOTATION}">',
                      f'        <mc:Ports xmlns:mc="{PORTS_NS}">']
            lines += [f'          <mc:Port connector={quoteattr(sys_c)} element={quoteattr(el)} '
                      f'elementConnector={quoteattr(el_c)} kind="{kind}"/>' for sys_c, el, el_c, kind in bindings]
            lines += ["        </mc:Ports>", "      </ssc:Annotation>", "    </ssd:Annotations>"]
        lines.append("  </ssd:System>")
        if units:
            lines.append("  <ssd:Units>")
            for u in sorted(units):
                a = " ".join(f'{k}="{v}"' for k, v in _units.parse(u).base_unit_attributes().items())
                lines.append(f'    <ssc:Unit name={quoteattr(u)}><ssc:BaseUnit {a}/></ssc:Unit>')
            lines.append("  </ssd:Units>")
        if stop_time is not None:
            lines.append(f'  <ssd:DefaultExperiment startTime="0.0" stopTime="{_fmt(stop_time)}"/>')
        lines.append("</ssd:SystemStructureDescription>\n")
        path.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", "\n".join(lines))
            for res, f in resources.items():
                z.write(f, res)
    return path


def validate_ssp(path):
    """Validate the archive's SSD against the SSP 1.0 schema with FMPy's reader; returns FMPy's
    ``SystemStructureDescription`` (raises :class:`ModelDescriptionError`)."""
    from fmpy.ssp.ssd import read_ssd
    data = read_member(path, "SystemStructure.ssd")
    parse_xml(data, f"{path}: SystemStructure.ssd")     # refuse DTDs/entities before lxml sees it
    try:
        return read_ssd(str(path), validate=True)
    except Exception as e:
        raise ModelDescriptionError(f"{path}: SystemStructure.ssd does not validate: {e}") from None


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


def read_ssp(path, *, extract_dir=None, validate: bool = True, loops: str = "error", **fmu_options) -> Diagram:
    """Read an ``.ssp`` into a diagram of :class:`FmuBlock` s (see module docstring).

    ``loops``: what to do with algebraic loops, as in :meth:`cosim.DiagramBuilder.build`
    (``"error"`` or ``"solve"``); FMUs that declare no output dependencies feed every output
    through from every input, so an SSP of such FMUs from another tool usually needs ``"solve"``.
    """
    path = Path(path)
    data = read_member(path, "SystemStructure.ssd")
    root = parse_xml(data, f"{path}: SystemStructure.ssd")
    if validate:
        validate_ssp(path)
    if root.tag != _q("ssd", "SystemStructureDescription"):
        raise ModelDescriptionError(f"{path}: SystemStructure.ssd has root {root.tag}, expected "
                                    f"ssd:SystemStructureDescription (SSP 1.0)")
    system = root.find(_q("ssd", "System"))
    if system is None:
        raise ModelDescriptionError(f"{path}: SystemStructure.ssd has no ssd:System")
    elements = system.find(_q("ssd", "Elements"))
    if elements is not None and elements.findall(_q("ssd", "System")):
        raise FmuError(f"{path}: nested systems are not supported")
    if system.find(_q("ssd", "SignalDictionaries")) is not None:
        raise FmuError(f"{path}: signal dictionaries are not supported")
    folder = safe_extract(path, extract_dir)
    b = DiagramBuilder(system.get("name") or path.stem)
    loaded: dict[str, FmuBlock] = {}
    comps = elements.findall(_q("ssd", "Component")) if elements is not None else []
    blocks = {}
    for comp in comps:
        name, src = comp.get("name"), comp.get("source")
        ctype = comp.get("type", FMU_TYPE)
        if ctype != FMU_TYPE:
            raise FmuError(f"{path}: component {name!r} has type {ctype!r}; only FMUs are supported")
        if not src or src.startswith(("http:", "https:", "file:", "/")):
            raise FmuError(f"{path}: component {name!r} has source {src!r}; only files inside the SSP are supported")
        fmu_file = (folder / src).resolve()
        if folder not in fmu_file.parents or not fmu_file.is_file():
            raise FmuError(f"{path}: component {name!r} refers to {src!r}, which is not a file in the archive")
        block = loaded.get(src)
        if block is None:
            block = FmuBlock(fmu_file, name=name, extract_dir=extract_dir, **fmu_options)
            loaded[src] = block
        blocks[name] = block
        b.add(name, block)
        reverse = {v: k for k, v in block.fmi_names.items()}
        for pb in comp.findall(f"{_q('ssd', 'ParameterBindings')}/{_q('ssd', 'ParameterBinding')}"):
            if pb.get("source"):
                raise FmuError(f"{path}: component {name!r}: referenced parameter files (.ssv) are not supported")
            if pb.find(_q("ssd", "ParameterMapping")) is not None:
                raise FmuError(f"{path}: component {name!r}: parameter mappings are not supported")
            prefix = pb.get("prefix") or ""
            for p in pb.iter(_q("ssv", "Parameter")):
                pname = p.get("name")
                if prefix and pname.startswith(prefix):
                    pname = pname[len(prefix):]
                if pname.startswith(name + "."):
                    pname = pname[len(name) + 1:]
                local = reverse.get(pname)
                if local is None:
                    raise FmuError(f"{path}: parameter {pname!r} of component {name!r} is not a variable of "
                                   f"its FMU ({block.model_description.modelName})")
                child = next(iter(p), None)
                if child is None:
                    continue
                kind = child.tag.split("}")[-1]
                val = child.get("value")
                if kind == "Real":
                    unit = child.get("unit")
                    x = float(val)
                    var = block.variables[local]
                    if unit and not _units.same(unit, var.unit):
                        sc, off = _units.conversion(unit, var.unit)
                        x = sc * x + off
                    b.set(f"{name}.{local}", x)
                elif kind in ("Integer", "Enumeration"):
                    b.set(f"{name}.{local}", int(val))
                elif kind == "Boolean":
                    b.set(f"{name}.{local}", val.strip().lower() in ("true", "1"))
                else:
                    raise FmuError(f"{path}: parameter {pname!r} has unsupported type {kind}")
    connectors = system.findall(f"{_q('ssd', 'Connectors')}/{_q('ssd', 'Connector')}")
    sys_kinds = {c.get("name"): c.get("kind") for c in connectors}
    conns = system.find(_q("ssd", "Connections"))
    exported_in: dict[str, list] = {}
    taken_ports: set = set()

    def local(el, con):
        blk = blocks.get(el)
        if blk is None:
            raise FmuError(f"{path}: connection refers to unknown element {el!r}")
        rev = {v: k for k, v in blk.fmi_names.items()}
        if con not in rev:
            raise FmuError(f"{path}: element {el!r} has no connector {con!r}")
        return f"{el}.{rev[con]}"
    for c in (conns.findall(_q("ssd", "Connection")) if conns is not None else []):
        se, sc_, ee, ec = c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector")
        lt = c.find(_q("ssc", "LinearTransformation"))
        if se is None and ee is not None:
            exported_in.setdefault(sc_, []).append(local(ee, ec))
            continue
        if ee is None and se is not None:
            b.export_output(identifier(ec, taken_ports), local(se, sc_))   # "y[1]" -> "y_1_"
            continue
        if se is None and ee is None:
            raise FmuError(f"{path}: a connection between two system connectors is not supported")
        if lt is not None:
            b.connect(local(se, sc_), local(ee, ec), scale=float(lt.get("factor", 1.0)),
                      offset=float(lt.get("offset", 0.0)))
        else:
            src_v = blocks[se].variables[local(se, sc_).split(".", 1)[1]]
            dst_v = blocks[ee].variables[local(ee, ec).split(".", 1)[1]]
            b.connect(local(se, sc_), local(ee, ec),
                      convert_units=not _units.same(src_v.unit, dst_v.unit))
    for ann in system.findall(f"{_q('ssd', 'Annotations')}/{_q('ssc', 'Annotation')}"):
        if ann.get("type") != PORTS_ANNOTATION:
            continue
        for port in ann.iter(f"{{{PORTS_NS}}}Port"):
            sys_c, el, el_c, kind = (port.get("connector"), port.get("element"), port.get("elementConnector"),
                                     port.get("kind"))
            if kind == "input":
                exported_in.setdefault(sys_c, []).append(local(el, el_c))
            elif kind == "output":
                b.export_output(identifier(sys_c, taken_ports), local(el, el_c))
            else:
                raise FmuError(f"{path}: {PORTS_ANNOTATION} port {sys_c!r} has kind {kind!r}")
    for name, targets in exported_in.items():
        if sys_kinds.get(name) not in (None, "input", "parameter"):
            raise FmuError(f"{path}: system connector {name!r} feeds inputs but is a {sys_kinds[name]}")
        b.export_input(identifier(name, taken_ports), *targets)
    d = b.build(loops=loops)
    d.ssp_folder = folder
    return d
