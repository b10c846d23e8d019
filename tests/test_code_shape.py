"""The upper half of the package stays readable: no long or tangled function in problem/ and coupling/.

Facts anyone can recompute from the source (issue 15): no function longer than
:data:`MAX_LINES` lines (its docstring aside) and none with a cyclomatic complexity above
:data:`MAX_COMPLEXITY` (radon's count: one plus each branch, loop, boolean operator and
comprehension condition).
"""

import ast
from pathlib import Path

import pytest

radon = pytest.importorskip("radon.complexity")

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "subsim"
FOLDERS = ("problem", "coupling")
MAX_LINES = 80
MAX_COMPLEXITY = 20


def _sources():
    for folder in FOLDERS:
        yield from sorted((PACKAGE / folder).glob("*.py"))


def _functions(tree):
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


def _length(node) -> int:
    lines = node.end_lineno - node.lineno + 1
    doc = node.body[0] if node.body else None
    if isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant) and isinstance(doc.value.value, str):
        lines -= doc.end_lineno - doc.lineno + 1
    return lines


def test_no_function_is_longer_than_the_limit():
    long = []
    for path in _sources():
        for node in _functions(ast.parse(path.read_text())):
            if _length(node) > MAX_LINES:
                long.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name}: {_length(node)} lines")
    assert not long, f"functions above {MAX_LINES} lines (docstring aside):\n" + "\n".join(long)


def test_no_function_is_more_complex_than_the_limit():
    tangled = set()
    for path in _sources():
        for block in radon.cc_visit(path.read_text()):
            # classes list their methods, and methods are listed on their own too: a set keeps one of each
            for item in [block, *getattr(block, "methods", []), *getattr(block, "closures", [])]:
                if item.complexity > MAX_COMPLEXITY:
                    tangled.add(f"{path.relative_to(PACKAGE)}:{item.lineno} {item.fullname}: {item.complexity}")
    tangled = sorted(tangled)
    assert not tangled, f"functions above complexity {MAX_COMPLEXITY}:\n" + "\n".join(tangled)


def test_the_checks_see_a_long_and_tangled_function():
    # the two measures on a function made to fail both: they count what they claim to
    body = "\n".join(f"    if x == {i}:\n        return {i}" for i in range(MAX_COMPLEXITY + 1))
    source = f"def f(x):\n    \"\"\"Doc.\n\n    More.\n    \"\"\"\n{body}\n"
    node = next(_functions(ast.parse(source)))
    assert _length(node) == 1 + 2 * (MAX_COMPLEXITY + 1)
    assert radon.cc_visit(source)[0].complexity == MAX_COMPLEXITY + 2
