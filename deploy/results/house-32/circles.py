#!/usr/bin/env python3
"""File circles inside each crate: file A names a module of file B (`crate::b`, `super::b`,
`use crate::b::...`) and B names A's, directly or through others. Issue 32 asks for none.

    python3 deploy/results/house-32/circles.py [ROOT]
"""
import os
import re
import sys

CRATES = ["proto", "policy", "actor", "replay", "learner", "gateway", "run", "recorder",
          "deploy", "python"]


def module_of(src, path):
    rel = os.path.relpath(path, src)[:-3].split(os.sep)
    if rel[-1] in ("mod", "lib", "main"):
        rel = rel[:-1]
    return tuple(rel)


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else "."
    found = 0
    for krate in CRATES:
        src = os.path.join(root, krate, "src")
        mods = {}
        for d, _, names in os.walk(src):
            for n in names:
                if n.endswith(".rs"):
                    p = os.path.join(d, n)
                    mods[module_of(src, p)] = p
        edges = {m: set() for m in mods}
        for m, p in mods.items():
            text = open(p, encoding="utf-8").read()
            text = text.split("#[cfg(test)]")[0]  # tests may reach anywhere
            # Code only: comments (doc links among them) name modules without using them.
            text = "\n".join(re.sub(r"//.*", "", l) for l in text.split("\n"))
            for path in re.findall(r"\bcrate((?:::\w+)+)", text):
                parts = tuple(path.strip(":").split("::"))
                for k in range(len(parts), 0, -1):
                    if parts[:k] in mods and parts[:k] != m:
                        edges[m].add(parts[:k])
                        break
            for path in re.findall(r"\bsuper((?:::\w+)+)", text):
                parts = m[:-1] + tuple(path.strip(":").split("::"))
                for k in range(len(parts), 0, -1):
                    if parts[:k] in mods and parts[:k] != m:
                        edges[m].add(parts[:k])
                        break
        # A parent module naming its children is not a circle: drop edges to one's own
        # ancestors or descendants.
        for m in edges:
            edges[m] = {t for t in edges[m] if t[: len(m)] != m and m[: len(t)] != t}
        seen = set()
        for a in edges:
            for b in edges[a]:
                if a in reach(edges, b) and (b, a) not in seen:
                    seen.add((a, b))
                    found += 1
                    print(f"{krate}: {'/'.join(a) or 'lib'} <-> {'/'.join(b) or 'lib'}")
    print(f"{found} file circle(s)")


def reach(edges, start):
    out, todo = set(), [start]
    while todo:
        x = todo.pop()
        for y in edges.get(x, ()):
            if y not in out:
                out.add(y)
                todo.append(y)
    return out


if __name__ == "__main__":
    main()
