"""Graph analysis of a diagram: strongly connected components (iterative Tarjan) of the port graph,
algebraic loops and their tearing, the Gauss-Seidel step order and the output evaluation plan.

The port graph has a node per block input and output: an edge output -> input per connection and
input -> output inside a block for each direct feed-through (``Output(depends_on=...)``). A cycle
in it is an algebraic loop.
"""

from __future__ import annotations

import heapq

from .errors import AlgebraicLoopError
from .ports import ExportedOutput, PortRef


def _tarjan(nodes, edges) -> list[list]:
    """Strongly connected components (iterative Tarjan), in reverse topological order."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(edges.get(root, ())))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            advanced = False
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(edges.get(w, ()))))
                    advanced = True
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                out.append(comp)
    return out


def _find_cycle(comp: list, edges) -> list:
    """One cycle through a strongly connected component, as a list of nodes."""
    members = set(comp)
    start = comp[0]
    path, seen = [start], {start: 0}
    node = start
    while True:
        nxt = next(w for w in edges.get(node, ()) if w in members)
        if nxt in seen:
            return path[seen[nxt]:] + [nxt]
        seen[nxt] = len(path)
        path.append(nxt)
        node = nxt


def analyse(d) -> None:
    """Graph analysis of a diagram at build time: algebraic loops (Tarjan's strongly connected
    components of the port graph), the Gauss-Seidel step order, the output plan (with torn loops)
    and whether outputs after a Gauss-Seidel step are final. Sets the results on ``d``."""
    nodes, edges = [], {}
    for bname, block in d.blocks.items():
        for o, deps in block.feedthrough().items():
            nodes.append((bname, "out", o))
            for i in deps:
                edges.setdefault((bname, "in", i), []).append((bname, "out", o))
        for i in block.inputs:
            nodes.append((bname, "in", i))
    for c in d.connections:
        edges.setdefault((c.src.block, "out", c.src.port), []).append((c.dst.block, "in", c.dst.port))
    d._port_edges = edges
    comps = _tarjan(nodes, edges)
    loops = []
    for comp in comps:
        if len(comp) > 1 or comp[0] in edges.get(comp[0], ()):
            loops.append(comp)
    d.loop_ports = []
    d.loops: list[list[str]] = []
    for comp in loops:
        cyc = _find_cycle(comp, edges)
        names = [f"{b}.{p}" for b, _, p in cyc]
        d.loop_ports.append(names)
        d.loops.append(sorted({b for b, _, _ in comp}, key=list(d.blocks).index))
    if d.loops and d.loop_policy == "error":
        cyc = d.loop_ports[0]
        raise AlgebraicLoopError(
            f"algebraic loop in diagram {d.name!r}: {' -> '.join(cyc)} (every block on it feeds its "
            f"input straight through to its output); break it with a block that has state, declare the "
            f"outputs' depends_on, or build(loops='solve') to solve it iteratively", cycle=cyc)
    # step order (Gauss-Seidel): Kahn on the block graph in signal-flow order; a cycle (through a
    # block with state) is entered at the block with the fewest feed-through inputs left in it
    blk_edges: dict[str, set] = {b: set() for b in d.blocks}
    for c in d.connections:
        if c.src.block != c.dst.block:
            blk_edges[c.src.block].add(c.dst.block)
    indeg = {b: 0 for b in d.blocks}
    for src, ds in blk_edges.items():
        for dst in ds:
            indeg[dst] += 1
    order, remaining = [], list(d.blocks)
    while remaining:
        ready = [b for b in remaining if indeg[b] == 0]
        if not ready:
            left = set(remaining)
            ready = [min(remaining, key=lambda b: sum(
                1 for c in d.connections if c.dst.block == b and c.src.block in left
                and feeds_through(d, c.dst)))]
        b = ready[0]
        order.append(b)
        remaining.remove(b)
        for dst in blk_edges[b]:
            indeg[dst] -= 1
    d.step_order = order
    pos = {b: i for i, b in enumerate(order)}
    # output plan: the dependency DAG of output ports (strongly connected components condensed),
    # ordered by Kahn's algorithm that, among the evaluations free to go, follows the signal flow
    # (a block that samples its inputs in output(), such as a delay or a camera, then sees its
    # sources' values at the same time even without declared feed-through); each algebraic loop
    # is one ("loop", blocks, tear inputs) entry solved iteratively by the engine.
    comp_of = {node: i for i, comp in enumerate(comps) for node in comp}
    loop_set = {id(comp) for comp in loops}
    cedges: dict[int, set] = {i: set() for i in range(len(comps))}
    cindeg = [0] * len(comps)
    for a, bs in edges.items():
        for b in bs:
            ia, ib = comp_of[a], comp_of[b]
            if ia != ib and ib not in cedges[ia]:
                cedges[ia].add(ib)
                cindeg[ib] += 1
    prio = [min(pos[n[0]] for n in comp) for comp in comps]
    heap = [(prio[i], i) for i in range(len(comps)) if cindeg[i] == 0]
    heapq.heapify(heap)
    plan: list[tuple] = []
    while heap:
        _, i = heapq.heappop(heap)
        comp = comps[i]
        if id(comp) in loop_set:
            plan.append(("loop",) + tear(comp, edges))
        else:
            b, kind, _ = comp[0]
            if kind == "out" and not (plan and plan[-1] == ("block", b)):
                plan.append(("block", b))
        for j in cedges[i]:
            cindeg[j] -= 1
            if cindeg[j] == 0:
                heapq.heappush(heap, (prio[j], j))
    planned = {e[1] for e in plan if e[0] == "block"} | {b for e in plan if e[0] == "loop" for b in e[1]}
    for b in order:
        if d.blocks[b].outputs and b not in planned:
            plan.append(("block", b))
    d.output_plan = plan
    d.output_order = [b for e in plan for b in ([e[1]] if e[0] == "block" else e[1])]
    # whether outputs computed right after each Gauss-Seidel step are already final
    d.gs_outputs_final = not d.loops and all(
        pos[c.src.block] < pos[c.dst.block] or not feeds_through(d, c.dst)
        for c in d.connections)

def tear(comp, edges):
    """A small set of tear inputs that cuts every cycle of a loop component (greedy feedback
    edge set), and the block order that evaluates the torn loop in one pass."""
    members = set(comp)
    removed, tear = set(), []
    while True:
        sub = {n: [w for w in edges.get(n, ()) if w in members and (n, w) not in removed]
               for n in members}
        comps = _tarjan(sorted(members), sub)
        cyclic = [c for c in comps if len(c) > 1 or c[0] in sub.get(c[0], ())]
        if not cyclic:
            break
        cyc = _find_cycle(cyclic[0], sub)
        for a, b in zip(cyc, cyc[1:]):
            if a[1] == "out" and b[1] == "in":   # a connection edge
                removed.add((a, b))
                tear.append((b[0], b[2]))
                break
    seq: list[str] = []
    for c in reversed(comps):
        b = c[0][0]
        if c[0][1] == "out" and (not seq or seq[-1] != b):
            seq.append(b)
    for b, _, _ in sorted(members):
        if b not in seq:
            seq.append(b)
    return seq, tear

def feeds_through(d, ref: PortRef) -> bool:
    """Whether input ``ref`` feeds some output of its block straight through."""
    return any(ref.port in deps for deps in d.blocks[ref.block].feedthrough().values())

def exported_dependencies(d, ex: ExportedOutput) -> tuple[str, ...]:
    """The diagram inputs an exported output depends on directly (its ``depends_on``)."""
    start = (ex.src.block, "out", ex.src.port)
    reverse: dict = {}
    for a, bs in d._port_edges.items():
        for b in bs:
            reverse.setdefault(b, []).append(a)
    seen, todo = {start}, [start]
    while todo:
        n = todo.pop()
        for m in reverse.get(n, ()):
            if m not in seen:
                seen.add(m)
                todo.append(m)
    deps = []
    for name, inp in d.exported_inputs.items():
        if any((t.block, "in", t.port) in seen for t in inp.targets):
            deps.append(name)
    return tuple(deps)
