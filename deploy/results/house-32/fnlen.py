#!/usr/bin/env python3
"""The longest non-test functions (outside `mod tests` and the crates' tests/ directories) and
the largest files of the workspace's Rust sources, for issue 32's before/after: a function counts from its `fn`
line to the line of its closing brace (brace matching that skips strings, chars and
comments).

    python3 deploy/results/house-32/fnlen.py [ROOT] [--top N] [--min LINES]
"""
import os
import re
import sys

FN = re.compile(r'^\s*(pub(\([^)]*\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?(extern\s+"C"\s+)?fn\s+(\w+)')
CRATES = ["proto", "policy", "actor", "replay", "learner", "gateway", "run", "recorder",
          "deploy", "tests", "python"]


def strip(line, state):
    """The line without strings, char literals and comments; `state` carries /* */."""
    out, i = [], 0
    while i < len(line):
        if state["block"]:
            j = line.find("*/", i)
            if j < 0:
                return "".join(out)
            state["block"] = False
            i = j + 2
            continue
        c = line[i]
        if line.startswith("//", i):
            break
        if line.startswith("/*", i):
            state["block"] = True
            i += 2
            continue
        if c == '"':
            j = i + 1
            while j < len(line) and line[j] != '"':
                j += 2 if line[j] == "\\" else 1
            i = j + 1
            continue
        if c == "'" and re.match(r"'(\\.|[^\\'])'", line[i:]):
            i += len(re.match(r"'(\\.|[^\\'])'", line[i:]).group(0))
            continue
        out.append(c)
        i += 1
    return "".join(out)


def functions(path):
    lines = open(path, encoding="utf-8").read().split("\n")
    state = {"block": False}
    clean = [strip(l, state) for l in lines]
    in_tests = None
    out = []
    for n, l in enumerate(lines):
        if re.match(r"\s*mod tests\b", l):
            in_tests = n
        m = FN.match(l)
        if not m:
            continue
        depth, started = 0, False
        for k in range(n, len(lines)):
            for ch in clean[k]:
                if ch == "{":
                    depth += 1
                    started = True
                elif ch == "}":
                    depth -= 1
            if started and depth == 0:
                out.append((k - n + 1, m.group(7), n + 1, in_tests is not None and n > in_tests))
                break
            if not started and clean[k].rstrip().endswith(";"):
                break  # a declaration without a body
    return out, len(lines)


def main():
    args = sys.argv[1:]
    root = args[0] if args and not args[0].startswith("--") else "."
    top = int(args[args.index("--top") + 1]) if "--top" in args else 20
    least = int(args[args.index("--min") + 1]) if "--min" in args else 150
    fns, files = [], []
    for krate in CRATES:
        for d, dirs, names in os.walk(os.path.join(root, krate)):
            dirs[:] = [x for x in dirs if x not in ("target",) and not x.startswith(".")]
            for name in names:
                if name.endswith(".rs"):
                    p = os.path.join(d, name)
                    f, n = functions(p)
                    rel = os.path.relpath(p, root)
                    files.append((n, rel))
                    test_file = "/tests/" in "/" + rel.replace(os.sep, "/")
                    fns += [(ln, fn, rel, at, t or test_file) for ln, fn, at, t in f]
    long = sorted((x for x in fns if not x[4]), reverse=True)
    print(f"non-test functions over {least} lines: {sum(1 for x in long if x[0] > least)}")
    for ln, fn, rel, at, _ in long[:top]:
        print(f"  {ln:4d}  {rel}:{at} {fn}")
    print(f"largest files:")
    for n, rel in sorted(files, reverse=True)[:top]:
        print(f"  {n:5d}  {rel}")
    print(f"total: {sum(n for n, _ in files)} lines in {len(files)} files")


if __name__ == "__main__":
    main()
