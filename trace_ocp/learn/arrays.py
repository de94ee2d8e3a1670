"""The array format of a model set and its numpy evaluator.

Every output of a set is a :class:`~trace_ocp.learn.ir.ModelIR` (plain arrays and a few
scalars, built from a fitted scikit-learn estimator by :func:`trace_ocp.learn.ir.from_estimator`)
and is saved as

* a **header** in the manifest (``models.<output>``, JSON): ``kind`` (constant, linear, mlp,
  trees, kernel), ``source`` (the estimator it came from), ``n_in``, ``n_out``, the decision
  ``rule`` and ``class_codes`` of the classifier, ``out_scale`` / ``out_offset``, the kind's
  scalars (``constant``; ``linear_b``; the MLP's ``layer_sizes`` and ``activations``; the trees'
  counts, ``average`` and ``scale``; the kernel terms' kind, amplitude and σ₀²), and
  ``arrays``: the name, dtype and shape of every array it reads;
* its **arrays** in the set's one ``models.npz`` under ``<output>.<name>``: ``in_offset`` /
  ``in_scale`` (the StandardScaler's mean and scale), ``linear_w``, ``layer<i>.weights``
  (n_in × n_out, scikit-learn's ``coefs_``) and ``layer<i>.bias`` (float64, or float16: IEEE
  half values, :data:`HALF`), ``trees.*`` (first node of each tree, node feature (−1: leaf),
  float32 threshold rounded down, tree-relative children (at a leaf, ``left`` is its row of
  ``values``), leaf values, bagging feature subsets, the boosting prior), ``kernel.*`` (dual
  coefficients, support points divided by each term's length scales, raw support points of a
  dot-product term), and ``header``: the header itself as canonical JSON bytes, so that the
  manifest's copy, which no hash covers, is checked against the one the hashed file was
  written with (an edited activation or constant is refused, not flown).

The file is read with ``allow_pickle=False`` (numbers only, nothing executes) after its sha256
has been checked against the manifest (:mod:`trace_ocp.learn.persist`); :func:`unpack` then
refuses, with one line naming ``models.<output>.<field>``, any header or array that does not
describe a model this evaluator can run: an unknown kind, rule or activation, a missing, extra
or mistyped array, layer sizes that do not chain, a tree child that does not point forward
inside its tree (so every walk ends at a leaf), a feature index or leaf row out of range, a
value that is not finite.

:class:`ArrayModel` evaluates a ModelIR with numpy in scikit-learn's own order of operations
(``X @ W`` then ``+ b``, features cast to float32 before the tree comparisons, ``cdist`` on
the scaled support points), so its predictions equal scikit-learn's to rounding
(tests/test_arrays.py measures it); it offers the ``predict`` / ``predict_proba`` /
``classes_`` / ``n_features_in_`` that the decision code reads from an estimator.

Half-precision MLPs. A set may store an MLP layer's weights or biases as float16 (the
``half`` command rounds a set's MLP weights: :func:`trace_ocp.learn.convert.round_half`), so
that the onboard C stores them in 2 bytes (docs/onboard.md). Every float16 value is exact in
float32 and float64: the IR keeps the float16 arrays (their dtype is how the set is saved
again), and :class:`ArrayModel` computes in float64 on their exact float64 values, as it
does for any set, so Python, the C double and the C float builds all read the same numbers.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.spatial.distance import cdist
from scipy.special import expit

from trace_ocp.learn.ir import (
    ACTIVATIONS,
    BINARY_RULES,
    KERNELS,
    KINDS,
    RULES,
    ModelIR,
    from_estimator,
)

ARRAYS_FILE = "models.npz"
# Each output's header, as canonical JSON bytes, inside the (hashed) arrays file.
HEADER_KEY = "header"
_FLOAT, _INT, _F32 = "float64", "int64", "float32"
# The dtype of IEEE half-precision MLP arrays (module docstring, "Half-precision MLPs").
HALF = "float16"
_TREE_SCALARS = ("n_trees", "n_values", "n_tree_features", "average")


# ----------------------------------------------------------------------------------------------
# ModelIR ↔ header + arrays
# ----------------------------------------------------------------------------------------------

def to_arrays(ir: ModelIR) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The manifest header and the named arrays of one model (module docstring)."""
    header: dict[str, Any] = {"kind": ir.kind, "source": ir.source, "n_in": int(ir.n_in),
                              "n_out": int(ir.n_out), "rule": ir.rule,
                              "out_scale": float(ir.out_scale),
                              "out_offset": float(ir.out_offset)}
    if ir.class_codes is not None:
        header["class_codes"] = [int(c) for c in ir.class_codes]
    arrays: dict[str, np.ndarray] = {}
    if ir.in_offset is not None:
        arrays["in_offset"] = np.asarray(ir.in_offset, dtype=np.float64)
        arrays["in_scale"] = np.asarray(ir.in_scale, dtype=np.float64)
    if ir.kind == "constant":
        header["constant"] = float(ir.constant)
    elif ir.kind == "linear":
        header["linear_b"] = float(ir.linear_b)
        arrays["linear_w"] = np.asarray(ir.linear_w, dtype=np.float64)
    elif ir.kind == "mlp":
        header["activations"] = [layer["activation"] for layer in ir.layers]
        header["layer_sizes"] = [int(ir.layers[0]["weights"].shape[0]),
                                 *(int(layer["weights"].shape[1]) for layer in ir.layers)]
        for i, layer in enumerate(ir.layers):
            arrays[f"layer{i}.weights"] = _mlp_array(layer["weights"])
            arrays[f"layer{i}.bias"] = _mlp_array(layer["bias"])
    elif ir.kind == "trees":
        t = ir.trees
        header["trees"] = {k: int(t[k]) for k in _TREE_SCALARS} | {"scale": float(t["scale"])}
        for key, dtype in (("tree_start", np.int64), ("feature", np.int64),
                           ("threshold", np.float32), ("left", np.int64), ("right", np.int64),
                           ("values", np.float64), ("tree_features", np.int64),
                           ("init", np.float64)):
            if t[key] is not None:
                arrays[f"trees.{key}"] = np.asarray(t[key], dtype=dtype)
    elif ir.kind == "kernel":
        k = ir.kernel
        header["kernel"] = {"terms": [{"kind": term["kind"],
                                       "amplitude": float(term["amplitude"]),
                                       "sigma0_sq": float(term.get("sigma0_sq", 0.0))}
                                      for term in k["terms"]]}
        arrays["kernel.alpha"] = np.asarray(k["alpha"], dtype=np.float64)
        if k["raw_support"] is not None:
            arrays["kernel.raw_support"] = np.asarray(k["raw_support"], dtype=np.float64)
        for i, term in enumerate(k["terms"]):
            if "length_scale" in term:
                arrays[f"kernel.term{i}.length_scale"] = np.asarray(term["length_scale"],
                                                                    dtype=np.float64)
                arrays[f"kernel.term{i}.support"] = np.asarray(term["support"],
                                                               dtype=np.float64)
    header["arrays"] = {key: {"dtype": str(a.dtype), "shape": list(a.shape)}
                        for key, a in sorted(arrays.items())}
    return header, arrays


def _mlp_array(a: np.ndarray) -> np.ndarray:
    """An MLP array as saved: float16 stays float16 (a half-precision set), anything else
    float64."""
    a = np.asarray(a)
    return a if a.dtype == np.float16 else np.asarray(a, dtype=np.float64)


def _need(cond: bool, field: str, message: str) -> None:
    if not cond:
        raise ValueError(f"{field}: {message}")


def _int(header: Mapping[str, Any], key: str, field: str, lo: int = 0) -> int:
    value = header.get(key)
    _need(isinstance(value, int) and not isinstance(value, bool) and value >= lo,
          f"{field}.{key}", f"must be an integer >= {lo}, got {value!r:.60}")
    return int(value)


def _real(header: Mapping[str, Any], key: str, field: str) -> float:
    value = header.get(key)
    _need(isinstance(value, int | float) and not isinstance(value, bool)
          and math.isfinite(value), f"{field}.{key}", f"must be a finite number, got "
          f"{value!r:.60}")
    return float(value)


def _described(described: Mapping[str, Any], key: str, item: str) -> Any:
    """What the header's ``arrays`` says of array ``key`` under ``item`` ("shape",
    "dtype"), None if nothing."""
    entry = described.get(key)
    return entry.get(item) if isinstance(entry, dict) else None


def _length(described: Mapping[str, Any], key: str) -> int:
    """The first dimension the header gives array ``key`` (0 if it gives none): the node,
    leaf-value and support counts, which no scalar of the header repeats."""
    shape = _described(described, key, "shape")
    ok = isinstance(shape, list) and shape and isinstance(shape[0], int)
    return int(shape[0]) if ok else 0


def _expected_arrays(header: Mapping[str, Any], field: str) -> dict[str, tuple[str, tuple]]:
    """Name → (dtype, shape) of every array a header's model reads, from its scalars."""
    kind, n_in = header["kind"], header["n_in"]
    described = header.get("arrays")
    _need(isinstance(described, dict), f"{field}.arrays", "must be an object naming the arrays")
    out: dict[str, tuple[str, tuple]] = {}
    if "in_offset" in described:
        out["in_offset"] = out["in_scale"] = (_FLOAT, (n_in,))
    if kind == "linear":
        out["linear_w"] = (_FLOAT, (n_in,))
    elif kind == "mlp":
        sizes = header.get("layer_sizes")
        acts = header.get("activations")
        _need(isinstance(sizes, list) and len(sizes) >= 2
              and all(isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in sizes),
              f"{field}.layer_sizes", f"must be two or more positive integers, got {sizes!r:.60}")
        _need(isinstance(acts, list) and len(acts) == len(sizes) - 1
              and all(a in ACTIVATIONS for a in acts), f"{field}.activations",
              f"must be one of {ACTIVATIONS} per layer, got {acts!r:.80}")
        _need(sizes[0] == n_in, f"{field}.layer_sizes", f"the first layer reads {sizes[0]} "
              f"inputs, the model {n_in}")
        _need(sizes[-1] == header["n_out"], f"{field}.layer_sizes", f"the last layer has "
              f"{sizes[-1]} outputs, the model {header['n_out']}")
        _need("softmax" not in acts[:-1], f"{field}.activations", "softmax in a hidden layer")
        for i in range(len(acts)):
            for key, shape in ((f"layer{i}.weights", (sizes[i], sizes[i + 1])),
                               (f"layer{i}.bias", (sizes[i + 1],))):
                # float64, or IEEE half (module docstring): the header says which.
                half = _described(described, key, "dtype") == HALF
                out[key] = (HALF if half else _FLOAT, shape)
    elif kind == "trees":
        t = header.get("trees")
        _need(isinstance(t, dict), f"{field}.trees", "must be an object")
        counts = {k: _int(t, k, f"{field}.trees") for k in _TREE_SCALARS}
        _real(t, "scale", f"{field}.trees")
        _need(counts["n_trees"] >= 1 and counts["n_values"] >= 1, f"{field}.trees",
              "needs one tree and one value per leaf or more")
        _need(counts["average"] in (0, 1), f"{field}.trees.average", "must be 0 or 1")
        n_nodes, n_leaf_values = _length(described, "trees.feature"), _length(described,
                                                                              "trees.values")
        out["trees.tree_start"] = (_INT, (counts["n_trees"],))
        for key in ("feature", "left", "right"):
            out[f"trees.{key}"] = (_INT, (n_nodes,))
        out["trees.threshold"] = (_F32, (n_nodes,))
        out["trees.values"] = (_FLOAT, (n_leaf_values,))
        if counts["n_tree_features"]:
            out["trees.tree_features"] = (_INT, (counts["n_trees"] * counts["n_tree_features"],))
        if "trees.init" in described:
            out["trees.init"] = (_FLOAT, (counts["n_values"],))
    elif kind == "kernel":
        k = header.get("kernel")
        _need(isinstance(k, dict) and isinstance(k.get("terms"), list) and k["terms"],
              f"{field}.kernel.terms", "must be a non-empty list")
        n_sup = _length(described, "kernel.alpha")
        out["kernel.alpha"] = (_FLOAT, (n_sup,))
        for i, term in enumerate(k["terms"]):
            tf = f"{field}.kernel.terms[{i}]"
            _need(isinstance(term, dict) and term.get("kind") in KERNELS, f"{tf}.kind",
                  f"must be one of {KERNELS}")
            _real(term, "amplitude", tf)
            _real(term, "sigma0_sq", tf)
            if term["kind"] == "dot":
                out["kernel.raw_support"] = (_FLOAT, (n_sup, n_in))
            elif term["kind"] != "constant":
                out[f"kernel.term{i}.length_scale"] = (_FLOAT, (n_in,))
                out[f"kernel.term{i}.support"] = (_FLOAT, (n_sup, n_in))
    return out


def from_arrays(name: str, header: object, arrays: Mapping[str, np.ndarray]) -> ModelIR:
    """The ModelIR of a header and its arrays (keys without the ``<output>.`` prefix), after
    every check of the module docstring (``ValueError`` naming ``models.<name>.<field>``)."""
    field = f"models.{name}"
    _need(isinstance(header, dict), field, "must be an object")
    _need(header.get("kind") in KINDS, f"{field}.kind", f"must be one of {KINDS}, got "
          f"{header.get('kind')!r:.40}")
    _need(header.get("rule") in RULES, f"{field}.rule", f"must be one of {RULES}, got "
          f"{header.get('rule')!r:.40}")
    _need(isinstance(header.get("source"), str), f"{field}.source", "must be a string")
    n_in, n_out = _int(header, "n_in", field, 1), _int(header, "n_out", field, 1)
    out_scale, out_offset = _real(header, "out_scale", field), _real(header, "out_offset", field)
    rule = header["rule"]
    codes = header.get("class_codes")
    if rule != "none":
        n_classes = 2 if rule in BINARY_RULES else n_out
        _need(isinstance(codes, list) and len(codes) == n_classes and len(set(codes)) == n_classes
              and all(isinstance(c, int) and not isinstance(c, bool) for c in codes),
              f"{field}.class_codes", f"must be {n_classes} distinct integer codes (rule "
              f"{rule}), got {codes!r:.60}")
        _need(rule not in ("argmax", "argmax_logit") or n_out >= 2, f"{field}.n_out",
              f"rule {rule} needs two outputs or more")
    else:
        _need(n_out == 1, f"{field}.n_out", "a regressor has one output")
    expected = _expected_arrays(header, field)
    described = {k: (v.get("dtype"), tuple(v["shape"]))
                 if isinstance(v, dict) and isinstance(v.get("shape"), list) else v
                 for k, v in header["arrays"].items()}
    _need(described == expected, f"{field}.arrays", "do not match the model's kind and sizes "
          f"(expected {sorted(expected)})")
    if set(arrays) != set(expected):
        missing = sorted(set(expected) - set(arrays))
        extra = sorted(set(arrays) - set(expected))
        raise ValueError(f"{field}: {ARRAYS_FILE} lacks {missing} / has extra {extra}")
    for key, (dtype, shape) in expected.items():
        a = arrays[key]
        _need(str(a.dtype) == dtype and a.shape == shape, f"{field}.{key}",
              f"{a.dtype} {a.shape} in {ARRAYS_FILE}, the header says {dtype} {shape}")
        _need(a.dtype.kind != "f" or bool(np.all(np.isfinite(a))), f"{field}.{key}",
              "holds a value that is not finite")
    if "in_scale" in arrays:
        _need(bool(np.all(arrays["in_scale"] != 0.0)), f"{field}.in_scale", "holds a zero")
    ir = ModelIR(name, header["source"], header["kind"], n_in, n_out=n_out, rule=rule,
                 class_codes=None if codes is None else [int(c) for c in codes],
                 in_offset=arrays.get("in_offset"), in_scale=arrays.get("in_scale"),
                 out_scale=out_scale, out_offset=out_offset)
    kind = header["kind"]
    if kind == "constant":
        ir.constant = _real(header, "constant", field)
        _need(rule in ("none", "gt_half"), f"{field}.rule", f"{rule} for a constant")
    elif kind == "linear":
        ir.linear_w, ir.linear_b = arrays["linear_w"], _real(header, "linear_b", field)
        _need(rule in ("none", "gt_zero"), f"{field}.rule", f"{rule} for a linear model")
    elif kind == "mlp":
        acts = header["activations"]
        ir.layers = [{"weights": arrays[f"layer{i}.weights"], "bias": arrays[f"layer{i}.bias"],
                      "activation": act} for i, act in enumerate(acts)]
        want = {"none": ("identity",), "gt_half": ("logistic",), "argmax": ("softmax",)}
        _need(rule in want and acts[-1] in want[rule], f"{field}.activations",
              f"output {acts[-1]} with rule {rule}")
    elif kind == "trees":
        ir.trees = _tree_arrays(header["trees"], arrays, n_in, field)
        want = ("none", "argmax2", "ge_zero", "argmax", "argmax_logit")
        _need(rule in want, f"{field}.rule", f"{rule} for trees")
        n_values = ir.trees["n_values"]
        _need(n_values == (n_out if rule in ("argmax", "argmax_logit") else
                           2 if rule == "argmax2" else 1), f"{field}.trees.n_values",
              f"{n_values} values per leaf with rule {rule} and {n_out} outputs")
    else:
        ir.kernel = _kernel_arrays(header["kernel"], arrays)
        _need(rule == "none", f"{field}.rule", "a kernel model is a regressor")
    return ir


def _tree_arrays(t: Mapping[str, Any], arrays: Mapping[str, np.ndarray], n_in: int,
                 field: str) -> dict[str, Any]:
    start, feature = arrays["trees.tree_start"], arrays["trees.feature"]
    left, right = arrays["trees.left"], arrays["trees.right"]
    n_nodes, n_values = feature.size, int(t["n_values"])
    values = arrays["trees.values"]
    _need(values.size % n_values == 0, f"{field}.trees.values", f"{values.size} values are not "
          f"whole leaves of {n_values}")
    n_leaves = values.size // n_values
    _need(n_nodes >= 1 and start[0] == 0 and bool(np.all(np.diff(start) > 0))
          and start[-1] < n_nodes, f"{field}.trees.tree_start",
          "must start at 0 and rise inside the nodes")
    size = np.diff(np.append(start, n_nodes))
    tree = np.repeat(np.arange(start.size), size)
    local = np.arange(n_nodes) - start[tree]
    leaf = feature < 0
    inner = ~leaf
    n_tree_in = int(t["n_tree_features"]) or n_in
    _need(bool(np.all(feature >= -1)) and bool(np.all(feature < n_tree_in)),
          f"{field}.trees.feature", f"must be -1 (leaf) or a feature index < {n_tree_in}")
    for key, child in (("left", left), ("right", right)):
        # Children after their parent (scikit-learn's depth-first order) inside the tree:
        # every walk from a root goes forward and ends at a leaf.
        ok = (child[inner] > local[inner]) & (child[inner] < size[tree[inner]])
        _need(bool(np.all(ok)), f"{field}.trees.{key}", "a child does not point forward inside "
              "its tree")
    _need(bool(np.all((left[leaf] >= 0) & (left[leaf] < n_leaves))), f"{field}.trees.left",
          f"a leaf's row is outside the {n_leaves} leaves")
    tf = arrays.get("trees.tree_features")
    if tf is not None:
        _need(bool(np.all((tf >= 0) & (tf < n_in))), f"{field}.trees.tree_features",
              f"must index the {n_in} inputs")
    return {"n_trees": int(start.size), "n_values": n_values, "tree_start": start,
            "feature": feature, "threshold": arrays["trees.threshold"], "left": left,
            "right": right, "values": values, "tree_features": tf,
            "n_tree_features": int(t["n_tree_features"]), "average": int(t["average"]),
            "scale": float(t["scale"]), "init": arrays.get("trees.init")}


def _kernel_arrays(k: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    terms = []
    for i, head in enumerate(k["terms"]):
        term = {"kind": head["kind"], "amplitude": float(head["amplitude"])}
        if head["kind"] == "dot":
            term["sigma0_sq"] = float(head["sigma0_sq"])
        if f"kernel.term{i}.support" in arrays:
            term["length_scale"] = arrays[f"kernel.term{i}.length_scale"]
            term["support"] = arrays[f"kernel.term{i}.support"]
        terms.append(term)
    return {"terms": terms, "alpha": arrays["kernel.alpha"],
            "raw_support": arrays.get("kernel.raw_support")}


# ----------------------------------------------------------------------------------------------
# A set: headers + one npz
# ----------------------------------------------------------------------------------------------

def pack(irs: Mapping[str, ModelIR]) -> tuple[dict[str, dict[str, Any]], bytes]:
    """The manifest's ``models`` headers and the bytes of ``models.npz`` (keys sorted, no
    timestamps: the same models give the same bytes)."""
    headers, flat = {}, {}
    for name, ir in irs.items():
        headers[name], arrays = to_arrays(ir)
        flat.update({f"{name}.{key}": a for key, a in arrays.items()})
        flat[f"{name}.{HEADER_KEY}"] = np.frombuffer(_canonical(headers[name]), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **dict(sorted(flat.items())))
    return headers, buffer.getvalue()


def unpack(headers: Mapping[str, Any], blob: bytes, outputs: tuple[str, ...]
           ) -> dict[str, ModelIR]:
    """The ModelIR of every output from the manifest's ``models`` and the bytes of
    ``models.npz`` (read with ``allow_pickle=False``); ``ValueError`` naming the field (the
    caller names the file)."""
    try:
        with np.load(io.BytesIO(blob), allow_pickle=False) as data:
            flat = {key: np.asarray(data[key]) for key in data.files}
    except Exception as exc:  # any reading error (zip, header, object array): one line
        text = " ".join(str(exc).split())
        raise ValueError(f"does not read ({type(exc).__name__}: {text})") from None
    stray = sorted({key.split(".", 1)[0] for key in flat} - set(outputs))
    if stray:
        raise ValueError(f"holds arrays of {stray}, not outputs of the set")
    irs = {}
    for name in outputs:
        prefix = f"{name}."
        own = {key[len(prefix):]: a for key, a in flat.items() if key.startswith(prefix)}
        written = own.pop(HEADER_KEY, None)
        irs[name] = from_arrays(name, headers.get(name), own)
        # The header's scalars (activations, rule, constants) live in the manifest, which no
        # hash covers: the copy inside the hashed arrays file must be the same.
        if written is None or written.dtype != np.uint8 \
                or written.tobytes() != _canonical(headers[name]):
            raise ValueError(f"models.{name}: the manifest's header is not the one "
                             f"{ARRAYS_FILE} was written with (edited?)")
    return irs


def _canonical(header: Mapping[str, Any]) -> bytes:
    return json.dumps(header, sort_keys=True, separators=(",", ":")).encode()


# ----------------------------------------------------------------------------------------------
# The numpy evaluator
# ----------------------------------------------------------------------------------------------

class ArrayModel:
    """A ModelIR evaluated with numpy in scikit-learn's order of operations (module
    docstring); ``predict`` gives a regressor's values or a classifier's class codes,
    ``predict_proba`` the classifier's probabilities in ``classes_`` order."""

    def __init__(self, ir: ModelIR) -> None:
        self.ir = ir
        self.n_features_in_ = int(ir.n_in)
        # float64 copies of the layers, exact for float16 ones: a half-precision set is
        # computed as any other, in float64 (module docstring).
        self._layers = [{**layer, "weights": np.asarray(layer["weights"], dtype=np.float64),
                         "bias": np.asarray(layer["bias"], dtype=np.float64)}
                        for layer in ir.layers]
        if ir.classifier:
            self.classes_ = np.asarray(ir.class_codes, dtype=np.int64)
        if ir.kind == "trees":
            self._walk = tree_walk(ir.trees)

    def __repr__(self) -> str:
        return f"ArrayModel({self.ir.name}: {self.ir.kind}, {self.ir.source})"

    def _inputs(self, X: object) -> np.ndarray:
        x = np.asarray(X, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_features_in_:
            raise ValueError(f"X: {self.ir.name} reads (N, {self.n_features_in_}) features, "
                             f"got shape {x.shape}")
        ir = self.ir
        if ir.in_offset is not None:
            x = (x - ir.in_offset) / ir.in_scale
        return x

    def raw(self, X: object) -> np.ndarray:
        """(N, n_out) model values before the decision rule (and before ``out_scale`` /
        ``out_offset``): a regressor's value, a classifier's score or probabilities."""
        x = self._inputs(X)
        ir = self.ir
        if ir.kind == "constant":
            return np.full((x.shape[0], 1), ir.constant)
        if ir.kind == "linear":
            return (x @ ir.linear_w + ir.linear_b)[:, None]
        if ir.kind == "mlp":
            return _mlp_eval(self._layers, x)
        if ir.kind == "trees":
            return _trees_eval(ir.trees, self._walk, x)
        return _kernel_eval(ir.kernel, x)[:, None]

    def predict(self, X: object) -> np.ndarray:
        """(N,) regression values, or the classifier's class codes (``classes_``)."""
        if self.ir.classifier:
            return self.classes_[self.decide(X)[0]]
        return self.raw(X)[:, 0] * self.ir.out_scale + self.ir.out_offset

    def predict_proba(self, X: object) -> np.ndarray:
        """(N, n_classes) probabilities of a classifier, columns in ``classes_`` order."""
        if not self.ir.classifier:
            raise ValueError(f"{self.ir.name}: a regressor has no class probabilities")
        return self.decide(X)[1]

    def decide(self, X: object) -> tuple[np.ndarray, np.ndarray]:
        """(class index (N,), probabilities (N, n_classes)) by the IR's rule."""
        y = self.raw(X)
        rule = self.ir.rule
        if rule in ("argmax", "argmax_logit"):
            proba = _softmax(y) if rule == "argmax_logit" else y
            return np.argmax(y, axis=1), proba
        if rule == "argmax2":
            return (y[:, 1] > y[:, 0]).astype(np.int64), y
        s = y[:, 0]
        if rule == "gt_half":
            index, p1 = s > 0.5, s
        else:
            index, p1 = (s > 0.0) if rule == "gt_zero" else (s >= 0.0), expit(s)
        return index.astype(np.int64), np.stack([1.0 - p1, p1], axis=1)


def as_ir(name: str, model: Any, n_in: int, *, classifier: bool) -> ModelIR:
    """The array description of a model: an :class:`ArrayModel`'s own, a ModelIR as it is, a
    fitted estimator's exported (:func:`trace_ocp.learn.ir.from_estimator`)."""
    if isinstance(model, ArrayModel):
        return model.ir
    if isinstance(model, ModelIR):
        return model
    return from_estimator(name, model, n_in, classifier=classifier)


def _softmax(y: np.ndarray) -> np.ndarray:
    z = np.exp(y - y.max(axis=1, keepdims=True))
    return z / z.sum(axis=1, keepdims=True)


def _mlp_eval(layers: list[dict[str, Any]], x: np.ndarray) -> np.ndarray:
    # scikit-learn's _forward_pass_fast: activation = X @ W; += b; activation in place.
    h = x
    for layer in layers:
        h = h @ layer["weights"]
        h += layer["bias"]
        act = layer["activation"]
        if act == "relu":
            np.maximum(h, 0, out=h)
        elif act == "tanh":
            np.tanh(h, out=h)
        elif act == "logistic":
            expit(h, out=h)
        elif act == "softmax":
            tmp = h - h.max(axis=1)[:, None]
            np.exp(tmp, out=h)
            h /= h.sum(axis=1)[:, None]
    return h


def tree_walk(t: Mapping[str, Any]) -> dict[str, Any]:
    """Global node tables of a tree ensemble for a vectorised walk: every node's input
    column, children as global node ids (a leaf points to itself), leaf rows, and the
    number of steps after which every walk has reached its leaf."""
    start, feature = t["tree_start"], t["feature"]
    n_nodes = feature.size
    tree = np.repeat(np.arange(start.size), np.diff(np.append(start, n_nodes)))
    base = start[tree]
    leaf = feature < 0
    own = np.arange(n_nodes)
    column = np.where(leaf, 0, feature)
    if t["tree_features"] is not None:
        subsets = t["tree_features"].reshape(start.size, t["n_tree_features"])
        column = np.where(leaf, 0, subsets[tree, column])
    left, right = np.where(leaf, own, base + t["left"]), np.where(leaf, own, base + t["right"])
    # Level by level from the roots: the number of steps is the deepest leaf's depth (the
    # children point forward, checked in from_arrays, so this ends).
    steps, level = 0, start
    while True:
        level = level[~leaf[level]]
        if level.size == 0:
            break
        level = np.concatenate([left[level], right[level]])
        steps += 1
    return {"column": column, "left": left, "right": right,
            "leaf_row": np.where(leaf, t["left"], 0), "steps": steps}


def _trees_eval(t: Mapping[str, Any], walk: Mapping[str, Any], x: np.ndarray) -> np.ndarray:
    n = x.shape[0]
    # scikit-learn casts the inputs to float32 before it compares them with the thresholds.
    x32 = x.astype(np.float32)
    node = np.broadcast_to(t["tree_start"], (n, t["n_trees"])).copy()
    rows = np.arange(n)[:, None]
    for _ in range(walk["steps"]):
        go_left = x32[rows, walk["column"][node]] <= t["threshold"][node]
        node = np.where(go_left, walk["left"][node], walk["right"][node])
    leaf = t["values"].reshape(-1, t["n_values"])[walk["leaf_row"][node]]  # (N, T, V)
    y = np.zeros((n, t["n_values"])) if t["init"] is None else np.tile(t["init"], (n, 1))
    # One tree after the other, as scikit-learn accumulates them.
    for k in range(t["n_trees"]):
        y += t["scale"] * leaf[:, k]
    if t["average"]:
        y /= t["n_trees"]
    return y


def _kernel_eval(k: Mapping[str, Any], x: np.ndarray) -> np.ndarray:
    # Each term as scikit-learn's kernel computes it (cdist of the scaled points), summed in
    # order, then K @ alpha.
    gram = None
    for term in k["terms"]:
        kind, amp = term["kind"], term["amplitude"]
        if kind == "constant":
            value = np.full((x.shape[0], k["alpha"].size), amp)
        elif kind == "dot":
            value = amp * (np.inner(x, k["raw_support"]) + term["sigma0_sq"])
        elif kind == "rbf":
            d2 = cdist(x / term["length_scale"], term["support"], metric="sqeuclidean")
            value = amp * np.exp(-0.5 * d2)
        else:
            d = cdist(x / term["length_scale"], term["support"], metric="euclidean")
            if kind == "matern05":
                value = amp * np.exp(-d)
            elif kind == "matern15":
                d = d * math.sqrt(3)
                value = amp * ((1.0 + d) * np.exp(-d))
            else:
                d = d * math.sqrt(5)
                value = amp * ((1.0 + d + d**2 / 3.0) * np.exp(-d))
        gram = value if gram is None else gram + value
    return gram @ k["alpha"]
