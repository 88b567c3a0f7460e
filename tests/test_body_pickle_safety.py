"""Model pickles run nothing: a corpus of malicious pickles (every protocol, nested in a valid model,
REDUCE / BUILD / INST / OBJ / NEWOBJ / STACK_GLOBAL / extension codes / persistent ids, truncated after
the payload) is refused with an error naming the file and the global, and no payload takes effect."""

import _compat_pickle
import copyreg
import io
import os
import pickle
import subprocess

import numpy as np
import pytest
import scipy.sparse as sp

from toolkit.body.model import load_model
from toolkit.body.smpl_pickle import ChumpyArray, read_smpl_pickle
from toolkit.errors import UnderclothError


@pytest.fixture(scope="module")
def model_dict():
    m = load_model("test")
    return dict(v_template=m.v_template, f=m.f, shapedirs=m.shapedirs, J_regressor=sp.csc_matrix(m.J_regressor),
                weights=m.weights, parents=m.parents, gender="female")


def _payloads(marker):
    """(callable, args) pairs that each create `marker` when called."""
    code = f"open({str(marker)!r}, 'w').close()"
    return [(os.system, (f"touch {marker}",)), (eval, (code,)), (exec, (code,)),
            (subprocess.Popen, (["touch", str(marker)],)), (open, (str(marker), "w"))]


class _Reduce:
    def __init__(self, func, args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


def _global_names(func, protocol):
    """How the pickler spells `func`'s global at `protocol` (Python 2 names below protocol 3)."""
    module, name = func.__module__, func.__qualname__
    if protocol < 3:
        module, name = _compat_pickle.REVERSE_NAME_MAPPING.get((module, name), (module, name))
        module = _compat_pickle.REVERSE_IMPORT_MAPPING.get(module, module)
    return f"{module}.{name}"


def _refused(path, marker, *expected):
    with pytest.raises(UnderclothError, match="refused") as info:
        load_model(path)
    message = str(info.value)
    assert path.name in message and "nothing in it was run" in message
    for part in expected:
        assert part in message, message
    assert not marker.exists(), "the payload ran"


@pytest.mark.parametrize("protocol", range(6))
def test_reduce_payloads_nested_in_a_valid_model(tmp_path, model_dict, protocol):
    marker = tmp_path / "ran"
    for i, (func, args) in enumerate(_payloads(marker)):
        path = tmp_path / f"evil_{i}.pkl"
        path.write_bytes(pickle.dumps(dict(model_dict, extra=[{"x": _Reduce(func, args)}]), protocol=protocol))
        _refused(path, marker, _global_names(func, protocol))
        blob = pickle.dumps(_Reduce(func, args), protocol=protocol)
        path.write_bytes(blob)
        _refused(path, marker, _global_names(func, protocol))
        cut = blob.rindex(pickle.REDUCE) + 1  # truncated right after the payload's call
        path.write_bytes(blob[:cut])
        _refused(path, marker, _global_names(func, protocol))


def test_the_clean_model_of_the_corpus_loads(tmp_path, model_dict):
    for protocol in range(6):
        path = tmp_path / f"clean_{protocol}.pkl"
        path.write_bytes(pickle.dumps(model_dict, protocol=protocol))
        m = load_model(path)
        np.testing.assert_array_equal(m.v_template, model_dict["v_template"])
        np.testing.assert_allclose(m.J_regressor.toarray(), model_dict["J_regressor"].toarray())
        assert m.gender == "female"


def _handmade(tmp_path, name, blob):
    path = tmp_path / name
    path.write_bytes(blob)
    return path


def test_inst_obj_and_stack_global_opcodes(tmp_path):
    marker = tmp_path / "ran"
    cmd = f"touch {marker}".encode()
    inst = b"(S'" + cmd + b"'\nios\nsystem\n."
    obj = b"(cos\nsystem\nS'" + cmd + b"'\no."
    stack_global = (b"\x80\x04\x8c\x02os\x94\x8c\x06system\x94\x93\x94\x8c" + bytes([len(cmd)]) + cmd
                    + b"\x94\x85\x94R\x94.")
    memo_stack_global = stack_global.replace(b"\x94\x93", b"\x94h\x00h\x01\x93", 1)  # names via the memo
    for name, blob in (("inst.pkl", inst), ("obj.pkl", obj), ("stack.pkl", stack_global),
                       ("memo.pkl", memo_stack_global), ("stack_cut.pkl", stack_global[:-4])):
        _refused(_handmade(tmp_path, name, blob), marker, "os.system")
    # INST of an allowed stand-in: still refused (model files never use old-style instances)
    _refused(_handmade(tmp_path, "inst_ok.pkl", b"(ichumpy.ch\nCh\n."), marker, "opcode INST")


def test_allowed_globals_cannot_be_turned_to_other_uses(tmp_path):
    marker = tmp_path / "ran"
    value = ChumpyArray.value
    # BUILD on the stand-in class itself (would replace its `value` for the whole process)
    build_class = b"\x80\x02cchumpy.ch\nCh\nq\x00N}q\x01X\x05\x00\x00\x00valueq\x02K\x01s\x86b."
    _refused(_handmade(tmp_path, "build.pkl", build_class), marker, "BUILD")
    assert ChumpyArray.value is value
    # REDUCE on a class that is allowed only as an argument
    _refused(_handmade(tmp_path, "ndarray.pkl", b"\x80\x02cnumpy\nndarray\nK\x03\x85R."), marker, "REDUCE")
    # SETITEM into an array, NEWOBJ of ndarray, dtype of a non-string, foreign codec
    _refused(_handmade(tmp_path, "dtype.pkl", b"\x80\x02cnumpy\ndtype\n]\x85R."), marker, "numpy.dtype of a list")
    _refused(_handmade(tmp_path, "newobj.pkl", b"\x80\x02cnumpy\nndarray\n)\x81."), marker, "NEWOBJ")
    _refused(_handmade(tmp_path, "codec.pkl", b"c_codecs\nencode\n(Vx\nVrot13\ntR."), marker, "rot13")


def test_extension_codes_and_persistent_ids(tmp_path):
    marker = tmp_path / "ran"
    cmd = f"touch {marker}".encode()
    ext = b"\x80\x02\x82\xf1X" + len(cmd).to_bytes(4, "little") + cmd + b"\x85R."
    copyreg.add_extension("posix", "system", 0xF1)  # registered in this process: still refused
    try:
        _refused(_handmade(tmp_path, "ext.pkl", ext), marker, "opcode EXT1")
    finally:
        copyreg.remove_extension("posix", "system", 0xF1)

    class Persistent(pickle.Pickler):
        def persistent_id(self, obj):
            return "payload" if obj == "p" else None

    for protocol in (0, 2):
        buf = io.BytesIO()
        Persistent(buf, protocol=protocol).dump({"v_template": "p"})
        _refused(_handmade(tmp_path, f"pers{protocol}.pkl", buf.getvalue()), marker, "PERSID")


def test_truncated_clean_pickle_and_python2_strings(tmp_path, model_dict):
    blob = pickle.dumps(model_dict, protocol=2)
    with pytest.raises(UnderclothError, match="short.pkl.*truncated or damaged"):
        load_model(_handmade(tmp_path, "short.pkl", blob[: len(blob) // 2]))
    # a Python 2 protocol-0 STRING with raw bytes (as numpy array data is stored there)
    py2 = _handmade(tmp_path, "py2.pkl", b"(dp0\nS'source'\np1\nS'\\xe9t\\xe9'\np2\ns.")
    assert read_smpl_pickle(py2, ("source",)) == {"source": "\xe9t\xe9"}
