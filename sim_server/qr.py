"""QR boards: OpenCV-encoded codes as textures and textured board meshes.

A board image is the QR symbol with the standard 4-module quiet zone, black on white, upscaled
with nearest neighbour to a square power-of-two texture. A board mesh is a thin box whose +x
face carries the whole image, read correctly when seen from +x with z up (texture u along +y,
the viewer's right; v along +z); its other faces are plain white. pybullet's box primitive
cannot do this: its texture coordinates per face are degenerate, and differ between
TinyRenderer and EGL. Files go to a cache directory, since pybullet loads meshes from files.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

QUIET_ZONE_MODULES = 4
"""Quiet zone of the QR standard (ISO/IEC 18004): 4 light modules on every side."""

DEFAULT_TEXTURE_PX = 512
"""Texture side in texels, a power of two for GL: >= 17 texels per module at 29 modules."""

DEFAULT_CORRECTION = cv2.QRCodeEncoder_CORRECT_LEVEL_M
"""Error correction level M (15 %): the strongest level at which every text here fits version
1 (21 modules; level M holds 14 bytes: ``youbot2/front`` has 13), so the modules stay as large
as the board allows (at level H the side codes took version 2, 25 modules on the same board,
and decoded worse at a distance and obliquely)."""

_QUIET_UV = 1.0 / 64.0
# A texture coordinate inside the quiet zone for every QR version (at most 185 modules with
# the zone: 1/64 of the side is < 3 modules in): white, for the board's plain faces.

_CACHE_ENV = "HANDOVER_ASSET_DIR"


@dataclass(frozen=True)
class QrCode:
    """A QR symbol as modules: `dark[i, j]` is True for a black module (row i from the top)."""

    text: str
    dark: np.ndarray
    """bool (modules, modules), quiet zone included."""

    @property
    def modules(self) -> int:
        """Modules per side including the quiet zone (29 for version 1)."""
        return int(self.dark.shape[0])

    @property
    def symbol_modules(self) -> int:
        """Modules per side of the symbol itself, without quiet zone (21 for version 1)."""
        return self.modules - 2 * QUIET_ZONE_MODULES

    @property
    def version(self) -> int:
        """QR version (symbol side = 17 + 4 * version modules)."""
        return (self.symbol_modules - 17) // 4


@dataclass(frozen=True)
class QrAsset:
    """Files for one QR board: texture PNG and a textured board mesh (OBJ + MTL)."""

    text: str
    side_m: float
    """Edge of the square code face, quiet zone included, metres."""
    modules: int
    """Modules per side including the quiet zone."""
    texture_path: Path
    obj_path: Path
    mtl_path: Path

    @property
    def module_m(self) -> float:
        """Edge of one module on the board, metres."""
        return self.side_m / self.modules


def encode(text: str, *, correction: int = DEFAULT_CORRECTION) -> QrCode:
    """Encode `text` with `cv2.QRCodeEncoder` and give it a 4-module quiet zone."""
    params = cv2.QRCodeEncoder.Params()
    params.correction_level = correction
    img = cv2.QRCodeEncoder.create(params).encode(text)
    if img is None or img.size == 0:
        raise ValueError(f"cv2.QRCodeEncoder could not encode {text!r}")
    dark = img < 128
    # OpenCV pads with its own (smaller) margin: crop to the symbol, then add the standard zone.
    rows = np.flatnonzero(dark.any(axis=1))
    cols = np.flatnonzero(dark.any(axis=0))
    symbol = dark[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
    if symbol.shape[0] != symbol.shape[1] or (symbol.shape[0] - 17) % 4 != 0:
        raise ValueError(f"unexpected QR symbol shape {symbol.shape} for {text!r}")
    return QrCode(text=text, dark=np.pad(symbol, QUIET_ZONE_MODULES, constant_values=False))


def texture_image(code: QrCode, size_px: int = DEFAULT_TEXTURE_PX) -> np.ndarray:
    """Nearest-neighbour upscale of the modules: uint8 (size_px, size_px, 3) RGB, row 0 = top."""
    if size_px < code.modules:
        raise ValueError(f"texture of {size_px} px cannot hold {code.modules} modules")
    idx = (np.arange(size_px) * code.modules) // size_px
    gray = np.where(code.dark[np.ix_(idx, idx)], 0, 255).astype(np.uint8)
    return np.repeat(gray[:, :, None], 3, axis=2)


def default_asset_dir() -> Path:
    """Cache folder for generated assets: $HANDOVER_ASSET_DIR or <tmp>/youbot-handover-assets."""
    env = os.environ.get(_CACHE_ENV)
    return Path(env) if env else Path(tempfile.gettempdir()) / "youbot-handover-assets"


def box_obj_text(
    size_m: tuple[float, float, float],
    *,
    centre_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    qr_front: bool = False,
) -> str:
    """Wavefront OBJ of a box with flat per-face normals, faces counter-clockwise from outside.

    With `qr_front` the +x face carries the whole texture (u along +y, v along +z: seen from +x
    with z up the image reads correctly; OBJ and pybullet put v=0 at the image bottom) and all
    other faces sample one texel in the middle of the top-left quiet-zone module (white).
    Without it every face carries the full texture.
    """
    half = [0.5 * s for s in size_m]
    v_lines: list[str] = []
    t_lines: list[str] = []
    n_lines: list[str] = []
    faces: list[str] = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            # In-face axes (a, b) ordered so that a x b = outward normal.
            a, b = (axis + 1) % 3, (axis + 2) % 3
            if sign < 0:
                a, b = b, a
            normal = [0.0, 0.0, 0.0]
            normal[axis] = sign
            n_lines.append("vn {:g} {:g} {:g}".format(*normal))
            front = qr_front and axis == 0 and sign > 0
            first = len(v_lines) + 1
            for ua, ub in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                v = list(centre_m)
                v[axis] += sign * half[axis]
                v[a] += ua * half[a]
                v[b] += ub * half[b]
                v_lines.append("v {:.6f} {:.6f} {:.6f}".format(*v))
                if front or not qr_front:
                    # For +x: a = y, b = z, so (ua, ub) -> (u, v) is (y, z) -> (right, up).
                    t_lines.append(f"vt {(ua + 1) / 2:g} {(ub + 1) / 2:g}")
                else:
                    t_lines.append(f"vt {_QUIET_UV:g} {1.0 - _QUIET_UV:g}")
            n = len(n_lines)
            i = [first + k for k in range(4)]
            faces.append(f"f {i[0]}/{i[0]}/{n} {i[1]}/{i[1]}/{n} {i[2]}/{i[2]}/{n}")
            faces.append(f"f {i[0]}/{i[0]}/{n} {i[2]}/{i[2]}/{n} {i[3]}/{i[3]}/{n}")
    return "\n".join(v_lines + t_lines + n_lines + faces + [""])


def board_obj_text(side_m: float, thickness_m: float, *, front_x_m: float = 0.0) -> str:
    """OBJ of a square QR board: the code on its +x face at x = `front_x_m`, depth behind it."""
    return box_obj_text(
        (thickness_m, side_m, side_m),
        centre_m=(front_x_m - thickness_m / 2, 0.0, 0.0),
        qr_front=True,
    )


def write_obj(path: Path, obj_text: str, *, texture_png: Path | None = None) -> Path:
    """Write an OBJ (from `box_obj_text`/`board_obj_text` without mtllib) to `path`; with a
    texture also a matte white MTL next to it, referenced from the OBJ."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if texture_png is not None:
        mtl_path = path.with_suffix(".mtl")
        # Matte white so that the texture is shown as is (no tint, no highlight).
        mtl = f"newmtl qr\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {Path(texture_png).name}\n"
        _atomic_write(mtl_path, mtl.encode(), skip_if_same=True)
        obj_text = f"mtllib {mtl_path.name}\n" + obj_text.replace("\nf ", "\nusemtl qr\nf ", 1)
    _atomic_write(path, obj_text.encode(), skip_if_same=True)
    return path


def make_qr_asset(
    text: str,
    side_m: float,
    thickness_m: float,
    *,
    front_x_m: float = 0.0,
    texture_px: int = DEFAULT_TEXTURE_PX,
    directory: Path | None = None,
) -> QrAsset:
    """Write texture PNG and textured board mesh (OBJ + MTL) of `text` (see `board_obj_text`).

    File names carry text, texture size and board geometry, because pybullet caches meshes by
    file name within a process: a different board must be a different file.
    """
    if side_m <= 0 or thickness_m <= 0:
        raise ValueError(f"board size must be positive, got {side_m} x {thickness_m} m")
    png = texture_png(text, texture_px=texture_px, directory=directory)
    dims = "_".join(str(round(v * 1e4)) for v in (side_m, thickness_m, front_x_m))
    obj = write_obj(
        png.with_name(f"{png.stem}_board_{dims}e-4m.obj"),
        board_obj_text(side_m, thickness_m, front_x_m=front_x_m),
        texture_png=png,
    )
    return QrAsset(
        text=text,
        side_m=side_m,
        modules=encode(text).modules,
        texture_path=png,
        obj_path=obj,
        mtl_path=obj.with_suffix(".mtl"),
    )


def texture_png(
    text: str, *, texture_px: int = DEFAULT_TEXTURE_PX, directory: Path | None = None
) -> Path:
    """Write (if needed) and return the texture PNG for `text`."""
    code = encode(text)
    directory = Path(directory) if directory is not None else default_asset_dir()
    directory.mkdir(parents=True, exist_ok=True)
    png = directory / f"{asset_stem(text)}_{texture_px}px.png"
    ok, buf = cv2.imencode(".png", texture_image(code, texture_px))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    _atomic_write(png, buf.tobytes(), skip_if_same=True)
    return png


def asset_stem(text: str) -> str:
    """File-name stem for the assets of `text`: readable, and unique per text."""
    # Readable and collision-free: sanitised text plus a short hash of the exact text.
    slug = re.sub(r"[^A-Za-z0-9]+", "_", text)[:32] or "qr"
    return f"qr_{slug}_{hashlib.sha1(text.encode()).hexdigest()[:8]}"


def _atomic_write(path: Path, data: bytes, *, skip_if_same: bool = False) -> None:
    # Several processes (sims, tests) may share the cache: write aside, then rename atomically.
    if skip_if_same and path.exists() and path.read_bytes() == data:
        return
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
