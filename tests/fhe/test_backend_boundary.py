"""Every OpenFHE call goes through `fhe.backend`: nothing else in src/ imports openfhe or calls
a method of OpenFHE's objects (contexts, ciphertexts, plaintexts, keys, parameters)."""

from __future__ import annotations

import ast
from pathlib import Path

import openfhe

SRC = Path(__file__).resolve().parents[2] / "src" / "ciphernav"
BACKEND = SRC / "fhe" / "backend.py"
_CLASSES = (openfhe.CryptoContext, openfhe.Ciphertext, openfhe.Plaintext, openfhe.PublicKey,
            openfhe.PrivateKey, openfhe.KeyPair, openfhe.CCParamsCKKSRNS)
#: OpenFHE's method names (CamelCase, as the binding spells them)
METHODS = {n for cls in _CLASSES for n in dir(cls) if n[:1].isupper()}


def _raw(node: ast.AST) -> str | None:
    """What in `node` touches OpenFHE directly, if anything."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names if a.name.split(".")[0] == "openfhe"]
        return f"import {names[0]}" if names else None
    if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "openfhe":
        return f"from {node.module} import ..."
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr in METHODS):
        return f".{node.func.attr}()"
    if isinstance(node, ast.Attribute) and node.attr == "ofhe":
        return "backend.ofhe"
    return None


def _raw_calls(path: Path) -> list[str]:
    """`path:line: what` for every direct use of OpenFHE in the module at `path`."""
    tree = ast.parse(path.read_text(), str(path))
    return [f"{path.relative_to(SRC.parent)}:{node.lineno}: {hit}" for node in ast.walk(tree)
            if (hit := _raw(node)) is not None]


def test_the_method_list_knows_the_calls_the_backend_makes():
    assert {"GetLevel", "EvalRotate", "InsertEvalMultKey", "GetKeyTag"} <= METHODS
    assert _raw_calls(BACKEND)


def test_no_module_but_the_backend_calls_openfhe():
    raw = [hit for path in sorted(SRC.rglob("*.py")) if path != BACKEND
           for hit in _raw_calls(path)]
    assert raw == [], "route these through ciphernav.fhe.backend:\n" + "\n".join(raw)
