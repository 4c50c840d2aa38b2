"""Rendering a diagram: a text listing (:func:`to_text`) and Graphviz DOT (:func:`to_dot`)."""

from __future__ import annotations

import numpy as np

from .ports import _index_text


def to_text(d) -> str:
    """A readable listing: blocks with their values, inputs with their sources, exported ports,
    loops and the step order."""
    lines = [f"diagram {d.name!r}: {len(d.blocks)} blocks, {len(d.connections)} connections"]
    for name, block in d.blocks.items():
        vals = d.values.get(name) or {}
        vs = ", ".join(f"{k}={_short(v)}" for k, v in vals.items())
        lines.append(f"  [{name}] {block.type_name}" + (f"  ({vs})" if vs else ""))
        for p, v in block.inputs.items():
            src = [f"{c.src}{c.annotation()}" for c in d.connections
                   if c.dst.block == name and c.dst.port == p]
            src += [f"<{e.name}>" for e in d.exported_inputs.values()
                    if any(t.block == name and t.port == p for t in e.targets)]
            lines.append(f"      in  {p:16s} [{v.unit}] <- {', '.join(src) if src else 'default ' + _short(v.start)}")
        for p, v in block.outputs.items():
            lines.append(f"      out {p:16s} [{v.unit}]")
    for e in d.exported_inputs.values():
        lines.append(f"  input  <{e.name}> -> {', '.join(map(str, e.targets))}")
    for e in d.exported_outputs.values():
        lines.append(f"  output <{e.name}> <- {e.src}")
    if d.loops:
        lines.append("  algebraic loops (solved iteratively): " +
                     "; ".join(" -> ".join(c) for c in d.loop_ports))
    lines.append(f"  step order: {' -> '.join(d.step_order)}")
    return "\n".join(lines)

def to_dot(d) -> str:
    """Graphviz DOT: blocks as record nodes with their ports, connections as edges."""
    out = [f'digraph "{d.name}" {{', "  rankdir=LR;", '  node [shape=record, fontsize=10];']
    for name, block in d.blocks.items():
        ins = "|".join(f"<i_{p}> {p}" for p in block.inputs) or " "
        outs = "|".join(f"<o_{p}> {p}" for p in block.outputs) or " "
        out.append(f'  "{name}" [label="{{{{{ins}}}|{name}\\n{block.type_name}|{{{outs}}}}}"];')
    for c in d.connections:
        plain = str(c).endswith(str(c.dst)) and c.src.index is None and c.dst.index is None
        src_i = _index_text(c.src.index) if c.src.index else ""
        dst_i = _index_text(c.dst.index) if c.dst.index else ""
        label = "" if plain else f' [label="{src_i}→{dst_i}"]'
        out.append(f'  "{c.src.block}":o_{c.src.port} -> "{c.dst.block}":i_{c.dst.port}{label};')
    for e in d.exported_inputs.values():
        out.append(f'  "in:{e.name}" [shape=cds, label="{e.name}"];')
        for t in e.targets:
            out.append(f'  "in:{e.name}" -> "{t.block}":i_{t.port};')
    for e in d.exported_outputs.values():
        out.append(f'  "out:{e.name}" [shape=cds, label="{e.name}"];')
        out.append(f'  "{e.src.block}":o_{e.src.port} -> "out:{e.name}";')
    out.append("}")
    return "\n".join(out)


def _short(v) -> str:
    a = np.asarray(v)
    if a.ndim == 0:
        return f"{a.item():g}" if a.dtype.kind == "f" else str(a.item())
    return f"array{a.shape}"
