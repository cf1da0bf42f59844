"""docs/ALGORITHM.md cannot go stale silently: every ``path:function`` it names is defined in that
file, every ``tests/...::test_name`` exists, and every line of the paper's Algorithms 1 and 2 and
each of its Eqs. (3)–(7) has its section."""
import ast
import re
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "ALGORITHM.md"

#: `a3c_ptf/transfer.py:transfer_weight`, `workers/actor.py:ActorWorker.run` (one backtick span)
CODE_REF = re.compile(r"`((?:[\w.-]+/)*[\w.-]+\.py):([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)?)`")
#: `tests/test_transfer.py::test_f_time`
TEST_REF = re.compile(r"`(tests/(?:[\w.-]+/)*[\w.-]+\.py)::(\w+)`")
#: a section heading such as "### Alg. 1 l. 2, 21, 23: for each thread … end for"
ALG_HEADING = re.compile(r"^### Alg\. ([12]) l\. ([\d, ]+):", re.M)
EQ_HEADING = re.compile(r"^### Eq\. \((\d)\):", re.M)
#: lines as printed (\STATE, \FOR, \REPEAT, \UNTIL, \IF, \ENDIF, \ENDFOR each take one)
ALG_LINES = {"1": 23, "2": 9}


def _text() -> str:
    return DOC.read_text(encoding="utf-8")


def _code_refs() -> list[tuple[str, str]]:
    return sorted(set(CODE_REF.findall(_text())))


def _test_refs() -> list[tuple[str, str]]:
    return sorted(set(TEST_REF.findall(_text())))


@lru_cache(maxsize=None)
def _definitions(path: str) -> frozenset[str]:
    """Top-level functions and classes of a file, and ``Class.method`` for their methods."""
    tree = ast.parse((ROOT / path).read_text(encoding="utf-8"), filename=path)
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        if isinstance(node, ast.ClassDef):
            names.update(f"{node.name}.{item.name}" for item in node.body
                         if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)))
    return frozenset(names)


def test_the_map_names_functions_and_tests_at_all():
    # a broken pattern would make the two checks below pass on nothing
    assert len(_code_refs()) >= 60
    assert len(_test_refs()) >= 50


@pytest.mark.parametrize("path,name", _code_refs(), ids=lambda x: x)
def test_every_named_function_is_defined_in_its_file(path, name):
    assert (ROOT / path).is_file(), f"docs/ALGORITHM.md names {path}, which does not exist"
    assert name in _definitions(path), f"docs/ALGORITHM.md names {path}:{name}, not defined there"


@pytest.mark.parametrize("path,name", _test_refs(), ids=lambda x: x)
def test_every_named_test_exists(path, name):
    assert (ROOT / path).is_file(), f"docs/ALGORITHM.md names {path}, which does not exist"
    assert name.startswith("test"), f"{path}::{name} is not a test function's name"
    assert name in _definitions(path), f"docs/ALGORITHM.md names {path}::{name}, not defined there"


def test_every_algorithm_line_and_equation_has_its_section():
    text = _text()
    covered = {alg: set() for alg in ALG_LINES}
    for alg, lines in ALG_HEADING.findall(text):
        for line in lines.split(","):
            covered[alg].add(int(line))
    for alg, n in ALG_LINES.items():
        assert covered[alg] == set(range(1, n + 1)), \
            f"Alg. {alg}: lines {sorted(set(range(1, n + 1)) ^ covered[alg])} have no (or a wrong) section"
    assert sorted(int(n) for n in EQ_HEADING.findall(text)) == [3, 4, 5, 6, 7]


def test_the_patterns_read_what_they_should():
    sample = ("`a3c_ptf/options.py:epsilon_greedy` and `workers/actor.py:ActorWorker.run`, "
              "`tests/test_options.py::test_epsilon_greedy`, not `--xi 0.001` or `Eq. (5)`")
    assert CODE_REF.findall(sample) == [("a3c_ptf/options.py", "epsilon_greedy"),
                                        ("workers/actor.py", "ActorWorker.run")]
    assert TEST_REF.findall(sample) == [("tests/test_options.py", "test_epsilon_greedy")]
    assert not CODE_REF.findall("`tests/test_options.py::test_epsilon_greedy`")
