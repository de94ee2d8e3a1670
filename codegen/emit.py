"""The one generated C file, ``trace_data.c``: static const initialisers, a comment per field.

The text depends only on the models, the config and the provenance strings, never on the time
or the machine, so regenerating gives the same bytes (CI checks it). Floating-point values are
written as the shortest decimal that reads back as the same double (``repr``); float32 tree
thresholds as the shortest decimal that reads back as the same float32, with an ``f`` suffix;
the MLP weights of a half-precision set (every MLP layer's weights float16,
:func:`half_weights`) as their IEEE binary16 bit patterns, ``TRACE_HALF(0x3c00)``
(trace_internal.h: the patterns with ``-DTRACE_HALF_WEIGHTS``, their exact values otherwise).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from codegen.export import ACTIVATION, KERNEL, KIND, RULE, ModelIR

WIDTH = 100


def real(x: float) -> str:
    """A C double literal that reads back as exactly ``x``."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"value: {x!r} cannot be exported (not finite)")
    text = repr(x)
    return text if ("." in text or "e" in text) else text + ".0"


def f32(x: np.float32) -> str:
    text = np.format_float_positional(np.float32(x), unique=True, trim="0")
    if not math.isfinite(float(x)):
        raise ValueError(f"threshold: {x!r} cannot be exported (not finite)")
    return (text if text.endswith("0") or "." in text else text + ".0") + "f"


def _rows(items: Iterable[str], indent: str = "    ") -> str:
    lines, line = [], indent
    for item in items:
        piece = item + ","
        if len(line) + len(piece) + 1 > WIDTH and line.strip():
            lines.append(line.rstrip())
            line = indent
        line += piece + " "
    if line.strip():
        lines.append(line.rstrip())
    return "\n".join(lines)


def array(ctype: str, name: str, values: Iterable[str], comment: str) -> str:
    items = list(values)
    return (f"/* {comment} */\nstatic const {ctype} {name}[{len(items)}] = {{\n"
            f"{_rows(items)}\n}};\n")


def reals(name: str, values: np.ndarray, comment: str) -> str:
    return array("trace_real", name, (real(v) for v in np.ravel(values)), comment)


class ArrayPool:
    """The ``trace_real`` arrays written so far, by their values: an array with the values of
    one already written is not written again, its users point at the first (the models fitted
    on the same rows share their input standardisation; 84 values of the default set)."""

    def __init__(self) -> None:
        self._names: dict[tuple[str, ...], str] = {}

    def reals(self, name: str, values: np.ndarray, comment: str, out: list[str]) -> str:
        """Append the array ``name`` to ``out`` unless its values are already written; returns
        the name to point at."""
        items = tuple(real(v) for v in np.ravel(values))
        first = self._names.get(items)
        if first is not None:
            out.append(f"/* {name}: {comment}, the values of {first} */\n")
            return first
        self._names[items] = name
        out.append(array("trace_real", name, items, comment))
        return name


def ints(ctype: str, name: str, values: np.ndarray, comment: str) -> str:
    return array(ctype, name, (str(int(v)) for v in np.ravel(values)), comment)


def struct(ctype: str, name: str, fields: list[tuple[str, str]], *, static: bool = True,
           comment: str = "") -> str:
    body = "\n".join(f"    {value}, /* {field} */" for field, value in fields)
    head = f"/* {comment} */\n" if comment else ""
    return f"{head}{'static ' if static else ''}const {ctype} {name} = {{\n{body}\n}};\n"


def _ptr(name: str | None) -> str:
    return name if name is not None else "NULL"


def half_weights(irs: Iterable[ModelIR]) -> bool:
    """Whether the models have MLPs and every MLP layer's weights are float16 (a set rounded
    by ``python -m trace_ocp half``): then their weights are written as binary16 patterns."""
    layers = [layer for ir in irs if ir.kind == "mlp" for layer in ir.layers]
    return bool(layers) and all(np.asarray(layer["weights"]).dtype == np.float16
                                for layer in layers)


def halves(name: str, values: np.ndarray, comment: str) -> str:
    """A ``trace_weight`` array of float16 values as ``TRACE_HALF(bit pattern)``."""
    bits = np.ravel(np.asarray(values, dtype=np.float16)).view(np.uint16)
    return array("trace_weight", name, (f"TRACE_HALF(0x{int(b):04x})" for b in bits),
                 comment + ", IEEE half bit patterns")


def _mlp(ir: ModelIR, p: str, out: list[str], pool: ArrayPool, half: bool = False) -> str:
    """The layers of an MLP into ``out``; returns the address of its ``trace_mlp``. ``half``:
    its weights (float16) as binary16 patterns (:func:`half_weights`)."""
    layer_items = []
    for i, layer in enumerate(ir.layers):
        w, b = layer["weights"], layer["bias"]
        comment = f"layer {i} weights ({w.shape[0]} x {w.shape[1]}, row = input)"
        if half:
            wn = f"{p}_w{i}"
            out.append(halves(wn, w, comment))
        else:
            wn = pool.reals(f"{p}_w{i}", w, comment, out)
        bn = pool.reals(f"{p}_b{i}", b, f"layer {i} biases ({b.size})", out)
        layer_items.append(f"    {{{w.shape[0]}, {w.shape[1]}, "
                           f"{ACTIVATION[layer['activation']]}, {wn}, {bn}}}, "
                           f"/* layer {i}: n_in, n_out, {layer['activation']}, weights, "
                           "biases */")
    out.append(f"/* layers of {ir.name} */\nstatic const trace_layer {p}_layers"
               f"[{len(ir.layers)}] = {{\n" + "\n".join(layer_items) + "\n};\n")
    out.append(struct("trace_mlp", f"{p}_mlp", [("n_layers", str(len(ir.layers))),
                                                ("layers", f"{p}_layers")]))
    return f"&{p}_mlp"


def _trees(ir: ModelIR, p: str, out: list[str]) -> str:
    """The node arrays of a tree ensemble into ``out``; returns its ``trace_trees`` address."""
    t = ir.trees
    out.append(ints("int32_t", f"{p}_tree_start", t["tree_start"], "first node of each tree"))
    out.append(ints("int8_t", f"{p}_feature", t["feature"],
                    "node feature (-1: leaf)"))
    out.append(array("float", f"{p}_threshold", (f32(v) for v in t["threshold"]),
                     "node threshold, float32 rounded down (0 at leaves)"))
    out.append(ints("uint16_t", f"{p}_left", t["left"],
                    "left child (tree-relative); at a leaf: its row in the values"))
    out.append(ints("uint16_t", f"{p}_right", t["right"], "right child (tree-relative)"))
    out.append(reals(f"{p}_values", t["values"],
                     f"leaf values ({t['n_values']} per leaf"
                     + (": class probabilities" if t["n_values"] == 2 else "") + ")"))
    tf = None
    if t["tree_features"] is not None:
        tf = f"{p}_tree_features"
        out.append(ints("uint8_t", tf, t["tree_features"],
                        "model input read by each tree feature (bagging subsets)"))
    init = None
    if t["init"] is not None:
        init = f"{p}_init"
        out.append(reals(init, t["init"], "initial raw prediction (boosting prior)"))
    out.append(struct("trace_trees", f"{p}_trees", [
        ("n_trees", str(t["n_trees"])), ("n_values", str(t["n_values"])),
        ("tree_start", f"{p}_tree_start"), ("feature", f"{p}_feature"),
        ("threshold", f"{p}_threshold"), ("left", f"{p}_left"), ("right", f"{p}_right"),
        ("values", f"{p}_values"), ("tree_features", _ptr(tf)),
        ("n_tree_features", str(t["n_tree_features"])), ("average", str(t["average"])),
        ("scale", real(t["scale"])), ("init", _ptr(init))]))
    return f"&{p}_trees"


def _kernel(ir: ModelIR, p: str, out: list[str]) -> str:
    """The support points and terms of a kernel model into ``out``; returns its
    ``trace_kernel`` address."""
    k = ir.kernel
    n_sup = k["alpha"].size
    raw = None
    if k["raw_support"] is not None:
        raw = f"{p}_raw_support"
        out.append(reals(raw, k["raw_support"], f"support points ({n_sup} x {ir.n_in})"))
    items = []
    for i, term in enumerate(k["terms"]):
        ls = sup = None
        if "length_scale" in term:
            ls, sup = f"{p}_k{i}_length_scale", f"{p}_k{i}_support"
            out.append(reals(ls, term["length_scale"], f"term {i}: length scales"))
            out.append(reals(sup, term["support"],
                             f"term {i}: support points / length scales "
                             f"({n_sup} x {ir.n_in})"))
        items.append(f"    {{{KERNEL[term['kind']]}, {real(term['amplitude'])}, "
                     f"{real(term.get('sigma0_sq', 0.0))}, {_ptr(ls)}, {_ptr(sup)}}}, "
                     f"/* term {i}: {term['kind']}, amplitude, sigma0^2, length scales, "
                     "support */")
    out.append(reals(f"{p}_alpha", k["alpha"], f"dual coefficients ({n_sup})"))
    out.append(f"/* kernel terms of {ir.name} */\nstatic const trace_kernel_term "
               f"{p}_terms[{len(items)}] = {{\n" + "\n".join(items) + "\n};\n")
    out.append(struct("trace_kernel", f"{p}_kernel", [
        ("n_support", str(n_sup)), ("n_terms", str(len(items))), ("terms", f"{p}_terms"),
        ("raw_support", _ptr(raw)), ("alpha", f"{p}_alpha")]))
    return f"&{p}_kernel"


def model(ir: ModelIR, pool: ArrayPool | None = None, half: bool = False) -> tuple[str, str]:
    """C text for one model and the name of its ``trace_model`` object; ``pool``: the arrays of
    the models written before (one per data file), whose values are not written again;
    ``half``: MLP weights as binary16 patterns (:func:`half_weights` of the data file's
    models)."""
    pool = ArrayPool() if pool is None else pool
    p = f"m_{ir.name}"
    out: list[str] = []
    mlp = trees = kernel = in_off = in_sc = lin_w = None
    if ir.in_offset is not None:
        in_off = pool.reals(f"{p}_in_offset", ir.in_offset,
                            "input standardisation: mean (StandardScaler)", out)
        in_sc = pool.reals(f"{p}_in_scale", ir.in_scale,
                           "input standardisation: scale (StandardScaler)", out)
    if ir.kind == "linear":
        lin_w = pool.reals(f"{p}_w", ir.linear_w, f"linear weights ({ir.n_in})", out)
    elif ir.kind == "mlp":
        mlp = _mlp(ir, p, out, pool, half)
    elif ir.kind == "trees":
        trees = _trees(ir, p, out)
    elif ir.kind == "kernel":
        kernel = _kernel(ir, p, out)
    out.append(struct("trace_model", p, [
        ("name", f'"{ir.name}"'), ("feature_kind", str(ir.feature_kind)),
        ("kind", f"{KIND[ir.kind]} /* {ir.kind} */"),
        ("n_in", str(ir.n_in)), ("n_out", str(ir.n_out)),
        ("rule", f"{RULE[ir.rule]} /* {ir.rule} */"), ("class1_is_dc", str(ir.class1_is_dc)),
        ("in_offset", _ptr(in_off)), ("in_scale", _ptr(in_sc)),
        ("out_scale", real(ir.out_scale)), ("out_offset", real(ir.out_offset)),
        ("constant", real(ir.constant)), ("linear_w", _ptr(lin_w)),
        ("linear_b", real(ir.linear_b)), ("mlp", _ptr(mlp)), ("trees", _ptr(trees)),
        ("kernel", _ptr(kernel))], comment=f"model {ir.name}: {ir.source}"))
    return "\n".join(out), p
