#!/usr/bin/env python3
"""Checks the house rules: in src/ no two modules that import each other (directly or round a
circle) but tensor and autograd; in src/, shaders/, kernels_tests/, benches/ and examples/ no
function longer than 120 lines and no file longer than 500.

    python3 tools/check_structure.py        (exit 1 and a list of offences otherwise)

A module is a file (`ops/conv.rs` is `ops::conv`, `gpu/mod.rs` is `gpu`). It imports every
module it names by a `crate::` path — in code and in doc comments, since a doc link is a
dependency a reader follows too — and, in a folder's `mod.rs`, every child it names by a
relative path (`pool::BufferPool`), and in a child every sibling it names by `super::`
(`super::config::TrainConfig`). `super::` paths to the folder's own items are its private
parts and do not count.
"""
import os
import re
import sys

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
SRC = os.path.join(ROOT, "src")
# Where the size rules hold, and the files they read there.
SIZED = [("src", ".rs"), ("shaders", ".wgsl"), ("kernels_tests", ".rs"), ("benches", ".rs"), ("examples", ".rs")]
MAX_FN, MAX_FILE = 120, 500
# tensor and autograd are one unit split over two files: a Tensor carries its tape node.
ALLOWED = [{"tensor", "autograd"}]


def module_of(path):
    rel = os.path.relpath(path, SRC)[:-3].split(os.sep)
    if rel[-1] in ("mod", "lib"):
        rel = rel[:-1]
    return "::".join(rel) or "crate"


def files(top=SRC, ext=".rs"):
    for root, _, names in os.walk(top):
        for n in sorted(names):
            if n.endswith(ext):
                yield os.path.join(root, n)


def sized_files():
    for folder, ext in SIZED:
        yield from files(os.path.join(ROOT, folder), ext)


def code_of(text):
    """The text without plain `//` comments (doc comments `///`, `//!` stay)."""
    out = []
    for line in text.splitlines():
        m = re.search(r"(?<![/:])//(?![/!])", line)
        out.append(line[: m.start()] if m else line)
    return "\n".join(out)


def paths(text):
    """Every `crate::a::b` path, with `crate::a::{b, c::d}` groups expanded."""
    # `$crate::` in a macro is the path at the expansion site, not an import of this file.
    found = set(re.findall(r"(?<![$\w])crate::((?:[a-z_][a-z_0-9]*)(?:::[a-z_][a-z_0-9]*)*)", text))
    for m in re.finditer(r"(?<![$\w])crate::((?:[a-z_0-9]+::)*)\{([^;]*?)\}", text, re.S):
        for part in m.group(2).split(","):
            names = [x for x in (m.group(1) + part.strip().lstrip("{")).split("::") if re.match(r"^[a-z_][a-z_0-9]*$", x)]
            if names:
                found.add("::".join(names))
    return found


def graph():
    mods = {module_of(f): f for f in files() if "bin" not in module_of(f).split("::")}
    edges = {}
    for m, f in mods.items():
        text = code_of(open(f).read())
        named = set(paths(text))
        if "::" in m and not f.endswith("mod.rs"):
            # `super::sibling` from a child names another child of its folder: a real import
            # (the folder's own items through `super::` do not count, as the docstring says).
            folder = m.rsplit("::", 1)[0]
            for sibling in re.findall(r"(?<![:\w])super::([a-z_][a-z_0-9]*)", text):
                if f"{folder}::{sibling}" in mods:
                    named.add(f"{folder}::{sibling}")
        if f.endswith("mod.rs"):
            children = {c.split("::")[-1] for c in mods if c.startswith(m + "::") and c.count("::") == m.count("::") + 1}
            for c in children:
                if re.search(rf"(?<![:\w]){c}::", text):
                    named.add(f"{m}::{c}")
        deps = set()
        for p in named:
            parts = p.split("::")
            for k in range(len(parts), 0, -1):
                cand = "::".join(parts[:k])
                if cand in mods:
                    deps.add(cand)
                    break
        deps.discard(m)
        edges[m] = deps
    return edges


def circles(edges):
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    sys.setrecursionlimit(10000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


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
                out.append(f"{os.path.relpath(path, ROOT)}:{start + 1}: fn {m.group(6)} is {j - start + 1} lines (> {MAX_FN})")
            i = start + 1
        else:
            i += 1
    return out


def main():
    problems = []
    for comp in circles(graph()):
        if comp not in ALLOWED:
            problems.append("modules that import each other: " + " <-> ".join(sorted(comp)))
    for f in sized_files():
        lines = open(f).read().splitlines()
        if len(lines) > MAX_FILE:
            problems.append(f"{os.path.relpath(f, ROOT)}: {len(lines)} lines (> {MAX_FILE})")
        problems += long_functions(f, lines)
    for p in problems:
        print(p)
    print(f"{len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
