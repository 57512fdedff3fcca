#!/usr/bin/env python3
"""Checks the house rules of src/: the `use crate::` graph between modules has no circle
but the allowed ones, no function is longer than 120 lines, no file longer than 500.

    python3 tools/check_structure.py        (exit 1 and a list of offences otherwise)
"""
import os
import re
import sys

SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")
MAX_FN, MAX_FILE = 120, 500
# tensor and autograd are one unit split over two files: a Tensor carries its tape node.
ALLOWED_CYCLES = [{"tensor", "autograd"}]


def module_of(path):
    rel = os.path.relpath(path, SRC)[:-3].split(os.sep)
    if rel[-1] in ("mod", "lib"):
        rel = rel[:-1]
    return "::".join(rel) or "crate"


def files():
    for root, _, names in os.walk(SRC):
        for n in names:
            if n.endswith(".rs"):
                yield os.path.join(root, n)


def imports(text, module):
    out = set()
    parent = module.split("::")[:-1] if module != "crate" else []
    for m in re.finditer(r"\bsuper::([a-z_][a-z_0-9]*)", text):
        out.add("::".join(parent + [m.group(1)]))
    for m in re.finditer(r"crate::([a-z_][a-z_0-9]*(?:::[a-z_][a-z_0-9]*)*)", text):
        out.add(m.group(1))
    for m in re.finditer(r"crate::((?:[a-z_0-9]+::)*)\{([^;]*?)\}", text, re.S):
        prefix = m.group(1)
        for part in re.split(r",", m.group(2)):
            p = (prefix + part.strip().lstrip("{")).split("::")
            if p and re.match(r"^[a-z_][a-z_0-9]*$", p[0]):
                out.add("::".join(x for x in p if re.match(r"^[a-z_][a-z_0-9]*$", x)))
    return out


def main():
    mods = {module_of(f): f for f in files()}
    graph = {}
    for m, f in mods.items():
        text = "\n".join(l.split("//")[0] for l in open(f).read().splitlines())
        if "bin" in m.split("::"):
            continue
        deps = set()
        for path in imports(text, m if not f.endswith("mod.rs") else m + "::_"):
            parts = path.split("::")
            # longest prefix that names a module
            for k in range(len(parts), 0, -1):
                cand = "::".join(parts[:k])
                if cand in mods:
                    deps.add(cand)
                    break
        top = lambda x: x.split("::")[0]
        graph[m] = {d for d in deps if top(d) != top(m) or d.count("::") > 0 and m.count("::") > 0}
        graph[m].discard(m)
    problems = []
    # circles between top-level modules (a folder counts as one module)
    tops = {}
    for m, ds in graph.items():
        t = m.split("::")[0]
        tops.setdefault(t, set()).update(d.split("::")[0] for d in ds if d.split("::")[0] != t)
    problems += cycles(tops, "module")
    # circles between the files of one folder
    for t in {m.split("::")[0] for m in graph if "::" in m}:
        sub = {m: {d for d in ds if d.split("::")[0] == t and d != t} for m, ds in graph.items() if m.split("::")[0] == t and m != t}
        problems += cycles(sub, "file")
    for f in files():
        lines = open(f).read().splitlines()
        if len(lines) > MAX_FILE:
            problems.append(f"{os.path.relpath(f, SRC)}: {len(lines)} lines (> {MAX_FILE})")
        problems += long_functions(f, lines)
    for p in problems:
        print(p)
    print(f"{len(problems)} problems")
    return 1 if problems else 0


def cycles(graph, what):
    found, seen = [], set()
    def visit(n, stack):
        for d in sorted(graph.get(n, ())):
            if d in stack:
                cyc = stack[stack.index(d):]
                key = frozenset(cyc)
                if key not in seen and not any(key == frozenset(a) for a in ALLOWED_CYCLES):
                    seen.add(key)
                    found.append(f"{what} circle: {' -> '.join(cyc + [d])}")
            elif len(stack) < 8:
                visit(d, stack + [d])
    for n in sorted(graph):
        visit(n, [n])
    return found


def long_functions(path, lines):
    out = []
    fn = re.compile(r"^\s*(pub(\([a-z]+\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?fn\s+([a-zA-Z_0-9]+)")
    i = 0
    while i < len(lines):
        m = fn.match(lines[i])
        if m and not lines[i].rstrip().endswith(";"):
            depth, start, j, opened = 0, i, i, False
            while j < len(lines):
                code = re.sub(r'"(\\.|[^"\\])*"', '""', lines[j].split("//")[0])
                depth += code.count("{") - code.count("}")
                opened = opened or "{" in code
                if opened and depth <= 0:
                    break
                j += 1
            if j - start + 1 > MAX_FN:
                out.append(f"{os.path.relpath(path, SRC)}:{start + 1}: fn {m.group(6)} is {j - start + 1} lines (> {MAX_FN})")
            i = start + 1
        else:
            i += 1
    return out


if __name__ == "__main__":
    sys.exit(main())
