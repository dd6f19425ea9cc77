"""Low-level glTF 2.0 container: parse .glb / .gltf, read accessors (with the compression
extensions real tools emit), and write a GLB back.

Supported extensions for reading geometry:
- KHR_draco_mesh_compression (decoded with DracoPy)
- EXT_meshopt_compression / KHR_meshopt_compression (decoded with meshoptimizer)
- KHR_mesh_quantization (normalized / integer attributes are dequantised by `read_accessor`)
- KHR_materials_* and KHR_texture_transform are tolerated (ignored for the mesh layer).
"""

from __future__ import annotations

import base64
import json
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import numpy as np

from .errors import AnimaSparkError

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

COMPONENT_DTYPES = {
    5120: np.int8,
    5121: np.uint8,
    5122: np.int16,
    5123: np.uint16,
    5125: np.uint32,
    5126: np.float32,
}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}

# Extensions we can read (required ones outside this set are refused with a clear line).
SUPPORTED_EXTENSIONS = {
    "KHR_draco_mesh_compression",
    "EXT_meshopt_compression",
    "KHR_meshopt_compression",
    "KHR_mesh_quantization",
    "KHR_texture_transform",
    "KHR_materials_unlit",
    "KHR_materials_emissive_strength",
    "KHR_materials_specular",
    "KHR_materials_ior",
    "KHR_materials_transmission",
    "KHR_materials_volume",
    "KHR_materials_clearcoat",
    "KHR_materials_sheen",
    "KHR_lights_punctual",
    "KHR_texture_basisu",
    "EXT_texture_webp",
}


@dataclass
class GltfDocument:
    """A parsed glTF file: its JSON and its buffers (bytes), decompressed lazily."""

    path: Path
    json: dict[str, Any]
    buffers: list[bytes]
    _views: dict[int, bytes] = field(default_factory=dict, repr=False)
    _draco: dict[int, Any] = field(default_factory=dict, repr=False)

    # ------------------------------------------------------------------ helpers
    def err(self, field_: str, message: str) -> AnimaSparkError:
        return AnimaSparkError(self.path, field_, message)

    def get(self, key: str) -> list[dict[str, Any]]:
        return self.json.get(key, [])

    def item(self, key: str, index: Any, where: str) -> dict[str, Any]:
        items = self.get(key)
        if not isinstance(index, int) or not 0 <= index < len(items):
            raise self.err(where, f"expected an index into {key} (0..{len(items) - 1}), got {index!r}")
        return items[index]

    # ------------------------------------------------------------- buffer views
    def buffer_view(self, index: int, where: str = "bufferView") -> bytes:
        if index in self._views:
            return self._views[index]
        view = self.item("bufferViews", index, where)
        ext = view.get("extensions", {})
        meshopt = ext.get("EXT_meshopt_compression") or ext.get("KHR_meshopt_compression")
        if meshopt is not None:
            data = self._meshopt_view(index, meshopt)
        else:
            buf = self._buffer(view.get("buffer"), f"bufferViews[{index}].buffer")
            off = int(view.get("byteOffset", 0))
            length = int(view.get("byteLength", -1))
            if length < 0 or off + length > len(buf):
                raise self.err(
                    f"bufferViews[{index}]",
                    f"expected byteOffset+byteLength <= {len(buf)} (buffer size), got {off}+{length}"
                    " (truncated or corrupted file)",
                )
            data = buf[off : off + length]
        self._views[index] = data
        return data

    def buffer_range(self, index: Any, offset: int, length: int, where: str) -> bytes:
        """`length` bytes of buffer `index` from `offset`, checked against the buffer's size."""
        buf = self._buffer(index, f"{where}.buffer")
        if offset < 0 or length < 0 or offset + length > len(buf):
            raise self.err(
                where,
                f"expected byteOffset+byteLength <= {len(buf)} (buffer size), got {offset}+{length}"
                " (truncated or corrupted file)",
            )
        return bytes(buf[offset : offset + length])

    def _buffer(self, index: Any, where: str) -> bytes:
        if not isinstance(index, int) or not 0 <= index < len(self.buffers):
            raise self.err(where, f"expected a buffer index (0..{len(self.buffers) - 1}), got {index!r}")
        return self.buffers[index]

    def _meshopt_view(self, index: int, ext: dict[str, Any]) -> bytes:
        try:
            import meshoptimizer
        except ImportError as e:  # pragma: no cover - dependency is declared
            raise self.err(
                f"bufferViews[{index}].extensions.EXT_meshopt_compression",
                "needs the 'meshoptimizer' package (pip install meshoptimizer)",
            ) from e
        src = self._buffer(ext.get("buffer"), f"bufferViews[{index}].extensions.EXT_meshopt_compression.buffer")
        off, length = int(ext.get("byteOffset", 0)), int(ext["byteLength"])
        if off + length > len(src):
            raise self.err(f"bufferViews[{index}]", "meshopt data runs past the end of its buffer (truncated file)")
        raw = src[off : off + length]
        count, stride = int(ext["count"]), int(ext["byteStride"])
        mode, filt = ext.get("mode", "ATTRIBUTES"), ext.get("filter", "NONE")
        try:
            if mode == "ATTRIBUTES":
                # dtype=None: the package's raw-dtype mode allocates too small a buffer.
                out = meshoptimizer.decode_vertex_buffer(count, stride, raw)
                out = np.ascontiguousarray(out).view(np.uint8).reshape(-1)
                if filt == "OCTAHEDRAL":
                    out = meshoptimizer.decode_filter_oct(out, count, stride)
                elif filt == "QUATERNION":
                    out = meshoptimizer.decode_filter_quat(out, count, stride)
                elif filt == "EXPONENTIAL":
                    out = meshoptimizer.decode_filter_exp(out, count, stride)
                elif filt != "NONE":
                    raise self.err(
                        f"bufferViews[{index}].extensions.EXT_meshopt_compression.filter",
                        f"expected NONE, OCTAHEDRAL, QUATERNION or EXPONENTIAL, got {filt!r}",
                    )
            elif mode in ("TRIANGLES", "INDICES"):
                fn = meshoptimizer.decode_index_buffer if mode == "TRIANGLES" else meshoptimizer.decode_index_sequence
                # The package returns a uint32 array whatever the index size; 2-byte indices sit packed in it.
                out = np.ascontiguousarray(fn(count, stride, raw)).view(np.uint8)[: count * stride]
            else:
                raise self.err(
                    f"bufferViews[{index}].extensions.EXT_meshopt_compression.mode",
                    f"expected ATTRIBUTES, TRIANGLES or INDICES, got {mode!r}",
                )
        except AnimaSparkError:
            raise
        except Exception as e:  # decoder errors on corrupted data
            raise self.err(f"bufferViews[{index}]", f"meshopt decoding failed ({e}); the file is corrupted") from e
        return np.asarray(out).tobytes()

    # ---------------------------------------------------------------- accessors
    def read_accessor(self, index: int, where: str = "accessor") -> np.ndarray:
        """Accessor as a numpy array of shape (count, n_components) or (count,) for SCALAR.

        Normalised integer data is converted to float in [0, 1] or [-1, 1] (KHR_mesh_quantization);
        unnormalised integers keep their integer dtype. Sparse accessors are applied."""
        acc = self.item("accessors", index, where)
        ctype, atype = acc.get("componentType"), acc.get("type")
        if ctype not in COMPONENT_DTYPES or atype not in TYPE_SIZES:
            raise self.err(f"accessors[{index}]", f"expected a valid componentType/type, got {ctype!r}/{atype!r}")
        dtype = np.dtype(COMPONENT_DTYPES[ctype]).newbyteorder("<")
        ncomp, count = TYPE_SIZES[atype], int(acc.get("count", 0))
        if "bufferView" in acc:
            view = self.item("bufferViews", acc["bufferView"], f"accessors[{index}].bufferView")
            data = self.buffer_view(acc["bufferView"], f"accessors[{index}].bufferView")
            off = int(acc.get("byteOffset", 0))
            elem = dtype.itemsize * ncomp
            stride = int(view.get("byteStride", 0)) or elem
            # Matrices of 1-byte/2-byte components are column-padded to 4 bytes in glTF.
            if atype in ("MAT2", "MAT3") and dtype.itemsize < 4:
                raise self.err(f"accessors[{index}]", "padded small-component matrices are not supported")
            need = off + (count - 1) * stride + elem if count else 0
            if need > len(data):
                raise self.err(
                    f"accessors[{index}]",
                    f"expected {need} bytes in its bufferView, found {len(data)} (truncated or corrupted file)",
                )
            if stride == elem:
                arr = np.frombuffer(data, dtype=dtype, count=count * ncomp, offset=off).reshape(count, ncomp)
            else:
                rows = np.lib.stride_tricks.as_strided(
                    np.frombuffer(data, dtype=np.uint8, offset=off),
                    shape=(count, elem),
                    strides=(stride, 1),
                )
                arr = np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp)
            arr = arr.copy()
        else:
            arr = np.zeros((count, ncomp), dtype=dtype)
        sparse = acc.get("sparse")
        if sparse:
            arr = self._apply_sparse(index, arr, sparse, dtype, ncomp)
        if acc.get("normalized"):
            arr = _dequantize(arr)
        return arr[:, 0] if atype == "SCALAR" else arr

    def _apply_sparse(self, index: int, arr: np.ndarray, sparse: dict, dtype: np.dtype, ncomp: int) -> np.ndarray:
        n = int(sparse["count"])
        ind = sparse["indices"]
        idt = np.dtype(COMPONENT_DTYPES[ind["componentType"]]).newbyteorder("<")
        idata = self.buffer_view(ind["bufferView"], f"accessors[{index}].sparse.indices")
        idx = np.frombuffer(idata, dtype=idt, count=n, offset=int(ind.get("byteOffset", 0))).astype(np.int64)
        val = sparse["values"]
        vdata = self.buffer_view(val["bufferView"], f"accessors[{index}].sparse.values")
        vals = np.frombuffer(vdata, dtype=dtype, count=n * ncomp, offset=int(val.get("byteOffset", 0)))
        arr[idx] = vals.reshape(n, ncomp)
        return arr

    # -------------------------------------------------------------------- draco
    def draco_primitive(self, mesh_i: int, prim_i: int, prim: dict[str, Any]) -> dict[str, np.ndarray]:
        """Decode a KHR_draco_mesh_compression primitive into {'indices': ..., ATTRIBUTE: ...}."""
        key = (mesh_i, prim_i)
        if key in self._draco:
            return self._draco[key]
        ext = prim["extensions"]["KHR_draco_mesh_compression"]
        where = f"meshes[{mesh_i}].primitives[{prim_i}].extensions.KHR_draco_mesh_compression"
        try:
            import DracoPy
        except ImportError as e:  # pragma: no cover
            raise self.err(where, "needs the 'DracoPy' package (pip install DracoPy)") from e
        raw = self.buffer_view(ext.get("bufferView"), where + ".bufferView")
        try:
            mesh = DracoPy.decode(raw)
        except Exception as e:
            raise self.err(where, f"Draco decoding failed ({e}); the file is corrupted") from e
        out: dict[str, np.ndarray] = {"indices": np.asarray(mesh.faces, dtype=np.uint32).reshape(-1)}
        for name, uid in ext.get("attributes", {}).items():
            att = mesh.get_attribute_by_unique_id(uid)
            if att is None:
                raise self.err(where + f".attributes.{name}", f"Draco attribute id {uid} is not in the stream")
            data = np.asarray(att["data"])
            acc_i = prim["attributes"].get(name)
            if acc_i is not None:
                acc = self.item("accessors", acc_i, f"meshes[{mesh_i}].primitives[{prim_i}].attributes.{name}")
                dt = COMPONENT_DTYPES.get(acc.get("componentType"), np.float32)
                data = data.astype(dt)
                if acc.get("normalized"):
                    data = _dequantize(data)
            out[name] = data
        self._draco[key] = out
        return out

    # ------------------------------------------------------------------- images
    def image_bytes(self, index: int) -> bytes | None:
        img = self.item("images", index, "images")
        if "bufferView" in img:
            return self.buffer_view(img["bufferView"], f"images[{index}].bufferView")
        uri = img.get("uri")
        if uri is None:
            return None
        return _read_uri(self.path, uri, f"images[{index}].uri")


def _dequantize(arr: np.ndarray) -> np.ndarray:
    """glTF normalized integer to float (KHR_mesh_quantization rules)."""
    dt = arr.dtype
    if dt.kind == "f":
        return arr.astype(np.float32)
    info = np.iinfo(dt)
    if info.min < 0:
        return np.maximum(arr.astype(np.float32) / info.max, -1.0)
    return arr.astype(np.float32) / info.max


_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


def resolve_uri(path: Path, uri: Any, where: str) -> Path:
    """The file an external (non-data) `uri` of the glTF at `path` names, refused unless it resolves,
    after percent-decoding and symlinks, to a regular file inside the folder the glTF itself lies in.

    A model file is untrusted: `../x`, absolute paths, `file://`, other schemes, `%2e%2e`, NUL bytes and
    links out of the folder would otherwise let it read (and the export copy) any file the user can read."""
    if not isinstance(uri, str) or not uri:
        raise AnimaSparkError(path, where, f"expected a relative file uri or a data: uri, got {uri!r}")
    rel = unquote(uri)
    if "\0" in rel:
        raise AnimaSparkError(path, where, f"expected a file uri without NUL bytes, got {uri!r}")
    if _SCHEME.match(rel):
        raise AnimaSparkError(
            path, where, f"expected a relative file uri inside the model's folder or a data: uri, got {uri!r}"
        )
    if rel.startswith(("/", "\\")) or Path(rel).is_absolute():
        raise AnimaSparkError(path, where, f"expected a relative file uri inside the model's folder, got {uri!r}")
    root = path.resolve().parent
    try:
        target = (root / rel).resolve()
    except (OSError, RuntimeError, ValueError) as e:  # symlink loops, names too long
        raise AnimaSparkError(path, where, f"expected a readable file uri, got {uri!r} ({e})") from e
    if not target.is_relative_to(root):
        raise AnimaSparkError(
            path, where, f"expected a file inside the model's folder {root}, uri {uri!r} resolves outside it"
        )
    if not target.exists():
        raise AnimaSparkError(path, where, f"expected an external file next to the glTF, {target} does not exist")
    if not target.is_file():
        raise AnimaSparkError(path, where, f"expected a regular file, {target} is not one (uri {uri!r})")
    return target


def _read_uri(path: Path, uri: Any, where: str) -> bytes:
    if isinstance(uri, str) and uri.startswith("data:"):
        try:
            return base64.b64decode(uri.split(",", 1)[1])
        except Exception as e:
            raise AnimaSparkError(path, where, f"expected a base64 data URI ({e})") from e
    target = resolve_uri(path, uri, where)
    try:
        return target.read_bytes()
    except OSError as e:
        raise AnimaSparkError(path, where, f"expected a readable file, could not read {target} ({e.strerror})") from e


def load_document(path: str | Path) -> GltfDocument:
    """Parse a .glb or .gltf file. Raises AnimaSparkError on anything that is not valid glTF."""
    path = Path(path)
    if not path.exists():
        raise AnimaSparkError(path, None, "file does not exist")
    if not path.is_file():
        raise AnimaSparkError(path, None, "expected a file, got a directory")
    data = path.read_bytes()
    if data[:4] == GLB_MAGIC:
        doc_json, bin_chunk = _parse_glb(path, data)
    else:
        try:
            doc_json = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise AnimaSparkError(
                path, "header", "expected a glTF 2.0 file (binary 'glTF' magic or JSON), got neither"
            ) from e
        bin_chunk = None
    if not isinstance(doc_json, dict) or not isinstance(doc_json.get("asset"), dict):
        raise AnimaSparkError(path, "asset", "expected a glTF JSON object with an 'asset' field")
    version = str(doc_json["asset"].get("version", ""))
    if not version.startswith("2"):
        raise AnimaSparkError(path, "asset.version", f"expected glTF 2.x, got {version!r}")
    required = set(doc_json.get("extensionsRequired", []))
    unsupported = sorted(required - SUPPORTED_EXTENSIONS)
    if unsupported:
        raise AnimaSparkError(
            path,
            "extensionsRequired",
            f"{', '.join(unsupported)} is not supported; re-export without it "
            "(e.g. `gltf-transform copy in.glb out.glb` after decompressing)",
        )
    buffers: list[bytes] = []
    for i, buf in enumerate(doc_json.get("buffers", [])):
        length = int(buf.get("byteLength", 0))
        ext = buf.get("extensions", {})
        if "uri" in buf:
            b = _read_uri(path, buf["uri"], f"buffers[{i}].uri")
        elif i == 0 and bin_chunk is not None:
            b = bin_chunk
        elif ext.get("EXT_meshopt_compression", {}).get("fallback") or ext.get("KHR_meshopt_compression", {}).get(
            "fallback"
        ):
            b = bytes(length)  # fallback buffer: its views are all meshopt-compressed
        else:
            raise AnimaSparkError(path, f"buffers[{i}]", "expected a uri or the GLB BIN chunk, found neither")
        if len(b) < length:
            raise AnimaSparkError(
                path, f"buffers[{i}].byteLength", f"expected {length} bytes, found {len(b)} (truncated file)"
            )
        buffers.append(b)
    return GltfDocument(path=path, json=doc_json, buffers=buffers)


def _parse_glb(path: Path, data: bytes) -> tuple[dict, bytes | None]:
    if len(data) < 20:
        raise AnimaSparkError(path, "header", f"expected at least 20 bytes of GLB header, got {len(data)}")
    _, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise AnimaSparkError(path, "header.version", f"expected GLB version 2, got {version}")
    if length != len(data):
        raise AnimaSparkError(
            path,
            "header.length",
            f"expected the file to be {length} bytes as its header says, got {len(data)} (truncated or corrupted file)",
        )
    off, doc_json, bin_chunk = 12, None, None
    while off < len(data):
        if off + 8 > len(data):
            raise AnimaSparkError(path, f"chunk at byte {off}", "expected an 8-byte chunk header (corrupted file)")
        clen, ctype = struct.unpack_from("<II", data, off)
        if off + 8 + clen > len(data):
            raise AnimaSparkError(
                path, f"chunk at byte {off}", f"chunk length {clen} runs past the end of the file (corrupted file)"
            )
        body = data[off + 8 : off + 8 + clen]
        if ctype == CHUNK_JSON and doc_json is None:
            try:
                doc_json = json.loads(body.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                raise AnimaSparkError(path, "JSON chunk", f"expected valid UTF-8 JSON ({e})") from e
        elif ctype == CHUNK_BIN and bin_chunk is None:
            bin_chunk = body
        off += 8 + clen
    if doc_json is None:
        raise AnimaSparkError(path, "JSON chunk", "expected a JSON chunk first, found none")
    return doc_json, bin_chunk


def write_glb(path: str | Path, doc_json: dict[str, Any], bin_data: bytes) -> None:
    """Write a GLB (JSON + one BIN chunk) atomically."""
    from .io import atomic_path

    js = json.dumps(doc_json, separators=(",", ":")).encode("utf-8")
    js += b" " * ((4 - len(js) % 4) % 4)
    bin_data = bin_data + b"\0" * ((4 - len(bin_data) % 4) % 4)
    total = 12 + 8 + len(js) + (8 + len(bin_data) if bin_data else 0)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(struct.pack("<4sII", GLB_MAGIC, 2, total))
            f.write(struct.pack("<II", len(js), CHUNK_JSON))
            f.write(js)
            if bin_data:
                f.write(struct.pack("<II", len(bin_data), CHUNK_BIN))
                f.write(bin_data)
