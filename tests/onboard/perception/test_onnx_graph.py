"""Graph surgery helpers: backward closure and the in-graph ImageNet normaliser."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper

from onboard.perception import onnx_graph as og


def _toy_graph() -> onnx.GraphProto:
    # x -> Relu -> a -> Neg -> b ; x -> Abs -> c (unrelated) ; a + c -> d
    nodes = [
        helper.make_node("Relu", ["x"], ["a"], name="relu"),
        helper.make_node("Neg", ["a"], ["b"], name="neg"),
        helper.make_node("Abs", ["x"], ["c"], name="abs"),
        helper.make_node("Add", ["a", "c"], ["d"], name="add"),
    ]
    vi = helper.make_tensor_value_info("x", TensorProto.FLOAT, [2])
    return helper.make_graph(nodes, "toy", [vi], [helper.make_tensor_value_info("d", TensorProto.FLOAT, [2])])


def test_backward_closure_keeps_only_the_producers_in_order():
    g = _toy_graph()
    nodes, used = og.backward_closure(g, ["b"])
    assert [n.name for n in nodes] == ["relu", "neg"]
    assert {"x", "a", "b"} <= used and "c" not in used
    nodes, _ = og.backward_closure(g, ["b", "d"])
    assert [n.name for n in nodes] == ["relu", "neg", "abs", "add"]


def test_backward_closure_rejects_unknown_tensors():
    with pytest.raises(KeyError, match="nope"):
        og.backward_closure(_toy_graph(), ["nope"])


def test_normaliser_computes_imagenet_normalisation():
    nodes, inits = og.normaliser_nodes("y")
    graph = helper.make_graph(
        nodes,
        "norm",
        [og.image_input()],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, "height", "width"])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 14)], ir_version=7)
    onnx.checker.check_model(model)
    x = np.random.default_rng(0).uniform(0, 255, (1, 3, 5, 7)).astype(np.float32)
    y = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, {"image": x})[0]
    mean = np.array(og.IMAGENET_MEAN).reshape(1, 3, 1, 1)
    std = np.array(og.IMAGENET_STD).reshape(1, 3, 1, 1)
    np.testing.assert_allclose(y, (x / 255.0 - mean) / std, atol=1e-5)


def test_metadata_round_trip():
    model = helper.make_model(_toy_graph())
    og.set_metadata(model, {"oasis.patch_size": "14", "a": "1"})
    og.set_metadata(model, {"a": "2"})
    assert og.metadata(model) == {"oasis.patch_size": "14", "a": "2"}


def _attention_graph(heads: int = 2, head_dim: int = 4, perm_k: tuple[int, ...] = (0, 2, 3, 1)) -> onnx.ModelProto:
    """One self-attention block as PyTorch exports it (Shape/Gather/Concat head split, scaled q and k)."""
    d = heads * head_dim
    rng = np.random.default_rng(0)
    inits = [onnx.numpy_helper.from_array(rng.normal(0, 0.5, (d, d)).astype(np.float32), f"w_{n}") for n in "qkv"]
    c = float(head_dim**-0.25)
    consts = {
        "c_heads": np.array([heads], np.int64),
        "c_dim": np.array([head_dim], np.int64),
        "c_zero": np.array([0], np.int64),
        "c_one": np.array([1], np.int64),
        "c_d": np.array([d], np.int64),
        "c_scale": np.array(c, np.float32),
    }
    inits += [onnx.numpy_helper.from_array(v, k) for k, v in consts.items()]
    nodes = [
        helper.make_node("Shape", ["x"], ["shape"]),
        helper.make_node("Gather", ["shape", "c_zero"], ["b"], axis=0),
        helper.make_node("Gather", ["shape", "c_one"], ["s"], axis=0),
        helper.make_node("Concat", ["b", "s", "c_heads", "c_dim"], ["split"], axis=0),
    ]
    for n, perm in (("q", (0, 2, 1, 3)), ("k", perm_k), ("v", (0, 2, 1, 3))):
        nodes += [
            helper.make_node("MatMul", ["x", f"w_{n}"], [n]),
            helper.make_node("Reshape", [n, "split"], [f"{n}_r"]),
            helper.make_node("Transpose", [f"{n}_r"], [f"{n}_t"], perm=list(perm)),
        ]
    nodes += [
        helper.make_node("Mul", ["q_t", "c_scale"], ["q_s"]),
        helper.make_node("Mul", ["k_t", "c_scale"], ["k_s"]),
        helper.make_node("MatMul", ["q_s", "k_s"], ["logits"]),
        helper.make_node("Softmax", ["logits"], ["p"], axis=-1),
        helper.make_node("MatMul", ["p", "v_t"], ["o_h"]),
        helper.make_node("Transpose", ["o_h"], ["o_t"], perm=[0, 2, 1, 3]),
        helper.make_node("Concat", ["b", "s", "c_d"], ["merge"], axis=0),
        helper.make_node("Reshape", ["o_t", "merge"], ["out"]),
    ]
    graph = helper.make_graph(
        nodes,
        "attn",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, "n", d])],
        [
            helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, "n", d]),
            helper.make_tensor_value_info("k", TensorProto.FLOAT, [1, "n", d]),
        ],
        inits,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 14)], ir_version=8)


def test_fuse_attention_gives_one_node_computing_the_same_function():
    model = _attention_graph()
    x = np.random.default_rng(1).normal(0, 1, (1, 7, 8)).astype(np.float32)
    ref = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, {"x": x})
    assert og.fuse_attention(model, num_heads=2) == 1
    ops = [n.op_type for n in model.graph.node]
    assert ops.count("MultiHeadAttention") == 1 and "Softmax" not in ops and "Transpose" not in ops
    got = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, {"x": x})
    np.testing.assert_allclose(got[0], ref[0], atol=1e-5)
    np.testing.assert_array_equal(got[1], ref[1])  # the key projection stays an output (OASIS's ``keys``)


def test_fuse_attention_refuses_a_graph_it_does_not_understand():
    with pytest.raises(ValueError, match="heads"):
        og.fuse_attention(_attention_graph(heads=2), num_heads=4)  # wrong head count would fuse wrongly
    with pytest.raises(ValueError, match="perm"):
        og.fuse_attention(_attention_graph(perm_k=(0, 2, 1, 3)), num_heads=2)  # k not transposed for q k^T
