"""Import circles inside each crate of the workspace, found from `use` lines and paths.

A crate's modules form a tree (`src/a.rs` or `src/a/mod.rs` is `a`, `src/a/b.rs` is `a::b`). A
path in module S that names module T (`crate::x::y`, `super::x`, `self::x`, or `use` of either, with
`{...}` groups) is an edge between the two children of their deepest common ancestor that lead to
S and to T: siblings depend on each other, a parent on its children and back is not counted. A
name a module re-exports (`pub use b::Item;`) leads to the module it comes from. The edges of each
set of siblings must have no cycle; each cycle found is printed as `crate: a -> b -> a`, and the
exit status is 1 if there is any.

    python3 tests/import_circles.py [--why] [ROOT]

`--why` prints every edge with the path that makes it.
"""

import re
import sys
import tomllib
from pathlib import Path

IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
PATH = re.compile(r"\b(crate|super|self)((?:::" + IDENT + r")*)(::\{)?")


def modules(src):
    """Every module of a crate's `src` folder, as a tuple of names, mapped to its file."""
    found = {}
    for file in sorted(src.rglob("*.rs")):
        parts = list(file.relative_to(src).with_suffix("").parts)
        if parts[-1] == "mod" or (len(parts) == 1 and parts[0] in ("lib", "main")):
            parts = parts[:-1]
        if "bin" in parts[:1]:
            continue
        found[tuple(parts)] = file
    return found


def strip_comments(text):
    """The code of a file without comments, string contents and `#[cfg(test)]` items (a test may
    use what it likes)."""
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    text = re.sub(r'"(?:\\.|[^"\\])*"', '""', text)
    text = re.sub(r"//[^\n]*", "", text)
    while (m := re.search(r"#\[cfg\(test\)\]\s*mod\s+" + IDENT + r"\s*\{", text)):
        depth, i = 1, m.end()
        while i < len(text) and depth:
            depth += {"{": 1, "}": -1}.get(text[i], 0)
            i += 1
        text = text[: m.start()] + text[i:]
    return text


def group_items(text, start):
    """The paths of a `{...}` group starting at `start` (just after the brace), one level of
    nesting followed, as lists of names."""
    depth, i, item, items = 1, start, "", []
    while i < len(text) and depth:
        c = text[i]
        if c == "{":
            depth += 1
        elif c == "}":
            depth -= 1
        if depth == 1 and c == ",":
            items.append(item)
            item = ""
        elif depth >= 1 and not (depth == 1 and c == "{"):
            item += c
        i += 1
    items.append(item)
    out = []
    for entry in items:
        entry = entry.strip()
        head = re.match(r"((?:" + IDENT + r"::)*" + IDENT + r")", entry)
        if head:
            out.append(head.group(1).split("::"))
    return out


def references(text):
    """Each path the text names from `crate`, `super` or `self`: (anchor, names)."""
    for m in PATH.finditer(text):
        anchor, rest = m.group(1), [p for p in m.group(2).split("::") if p]
        if m.group(3):
            for item in group_items(text, m.end()):
                yield anchor, rest + item
        else:
            yield anchor, rest


def reexports(text):
    """The names a module re-exports, each mapped to the path it comes from (relative)."""
    out = {}
    for m in re.finditer(r"\bpub(?:\([a-z]+\))?\s+use\s+([^;]+);", text):
        body = m.group(1).strip()
        brace = body.find("{")
        if brace >= 0:
            prefix = [p for p in body[:brace].split("::") if p]
            items = group_items(body, brace + 1)
        else:
            prefix, items = [], [[p for p in body.split("::") if p]]
        for item in items:
            full = prefix + item
            if full and full[0] in ("crate", "super", "self"):
                continue
            out[full[-1]] = full
    return out


def resolve(path, known, exports):
    """The module a path names: the longest known prefix, followed through re-exports."""
    path = list(path)
    for _ in range(8):
        i = len(path)
        while i > 0 and tuple(path[:i]) not in known:
            i -= 1
        module = tuple(path[:i])
        rest = path[i:]
        if rest and rest[0] in exports.get(module, {}):
            path = list(module) + exports[module][rest[0]] + rest[1:]
            continue
        return module
    return module


def cycles(graph):
    """Every elementary cycle's first sighting in a depth-first walk, as a list of names."""
    found, state = [], {}

    def walk(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                found.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                walk(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            walk(node, [])
    return found


def test_only(known, texts):
    """The modules declared under `#[cfg(test)]` (`#[cfg(test)] mod tests;`), and theirs."""
    out = set()
    for module, text in texts.items():
        for m in re.finditer(r"#\[cfg\(test\)\]\s*(?:pub(?:\([a-z]+\))?\s+)?mod\s+(" + IDENT + r")\s*;", text):
            out.add(module + (m.group(1),))
    return {m for m in known if any(m[: len(t)] == t for t in out)}


def crate_cycles(src):
    known = modules(src)
    texts = {m: f.read_text() for m, f in known.items()}
    for module in test_only(known, texts):
        del texts[module]
    texts = {m: strip_comments(t) for m, t in texts.items()}
    exports = {m: reexports(t) for m, t in texts.items()}
    graphs = {}
    for module, text in texts.items():
        for anchor, names in references(text):
            if anchor == "crate":
                path = names
            elif anchor == "super":
                path = list(module[:-1]) + names
            else:
                path = list(module) + names
            target = resolve(path, known, exports)
            common = 0
            while common < min(len(module), len(target)) and module[common] == target[common]:
                common += 1
            if common == len(module) or common == len(target):
                continue
            parent = module[:common]
            graphs.setdefault(parent, {}).setdefault(module[common], set()).add(target[common])
            if WHY:
                print(f"  {'::'.join(module)} -> {'::'.join(target)} ({anchor}::{'::'.join(names)})")
    out = []
    for parent, graph in sorted(graphs.items()):
        for cycle in cycles(graph):
            out.append(" -> ".join("::".join(parent + (n,)) for n in cycle))
    return out


WHY = "--why" in sys.argv


def main():
    args = [a for a in sys.argv[1:] if a != "--why"]
    root = Path(args[0] if args else Path(__file__).resolve().parent.parent)
    workspace = tomllib.loads((root / "Cargo.toml").read_text())
    crates = [("dpdata", root / "src")] + [
        (tomllib.loads((root / m / "Cargo.toml").read_text())["package"]["name"], root / m / "src")
        for m in workspace["workspace"]["members"]
    ]
    failed = False
    for name, src in crates:
        for cycle in crate_cycles(src):
            print(f"{name}: {cycle}")
            failed = True
    if not failed:
        print(f"no import circle in {len(crates)} crates")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
