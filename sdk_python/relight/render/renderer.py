"""The run-time renderer: ``Renderer(bundle, device).render(look, mode)`` (spec/shading.md).

Work is organised per surface, because a Look changes surfaces independently:

1. **Pair work** (the expensive part, :func:`relight.render.shading.pair_sums`): for every covered
   shading subsample of a surface and every light, the four sums A1, A2, B1, B3 over the light's
   stored samples, resolved to pixels (summed per pixel). They depend on the geometry, the
   visibility pages, the perturbed normal (map, height scale, UV transform) and the shininess only.
   Occluded pages skip the light entirely, lit pages skip the pool (§15.7). Memory is bounded:
   subsamples in tiles, (subsample x sample) work in chunks of ``chunk_pairs``. Where ssUV >
   ssGeometry, the shading subsamples of one geometry subsample share its position, visibility and
   half vector, and that part is computed once for all of them
   (:func:`relight.render.shading.pair_sums_grouped`).
2. **Combination** (cheap, per pixel): material (base colour, reflectivity, R0) and the light
   multipliers turn the sums into radiance (:func:`relight.render.shading.combine_weights`).

The sums of step 1 are cached per surface under a *shading key* (shininess, map, height scale, UV
transform). A new Look recomputes step 1 only for surfaces whose key changed; base colour,
reflectivity, R0 and light multipliers never need it. ``delta`` mode keeps D(base) as an image.
The result is the same as a render from scratch: each surface's sums are always computed by the
same code over the same chunks, whatever else is rendered.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from relight.errors import Location, RelightError
from relight.features import require_features
from relight.format import FEATURES
from relight.look import ResolvedLook, SurfaceLook, load_look, read_map_file, resolve_look
from relight.limits import check_finite_image
from relight.maps import MapTooLarge, load_height_map, load_normal_map
from relight.model import BundleData, PAGE_LIT, PAGE_MIXED
from relight.reader import Bundle
from relight.threads import choose_threads
from relight.validate import validate as validate_bundle

from .scene import MemoryBundle, Scene, SurfaceData, as_bundle, load_scene
from .shading import combine_weights, pair_sums, pair_sums_grouped, perturb_normals

__all__ = ["Renderer", "RenderStats", "SUPPORTED_FEATURES", "RUNTIME_NAME", "LookLike", "Mode"]

#: Every 1.0 feature is implemented (checked with relight.require_features right after opening).
SUPPORTED_FEATURES = frozenset(FEATURES)
RUNTIME_NAME = "relight.render (torch)"
Mode = Literal["direct", "delta"]
LookLike = ResolvedLook | dict | str | os.PathLike | None

#: (subsample, sample) pairs per kernel call. CPU: 2^18 pairs keep the live float32 temporaries of
#: the kernel (1 MiB each) near the 2 MiB L2 per core; on this machine's Xeon the compiled kernel ran
#: ~2x slower at 4x that size (prototype: 4096 x 64 pairs 340 M pairs/s, 16384 x 64 74 M pairs/s).
#: CUDA: 2^25 pairs per launch so that launch and Python overhead (~0.1 ms per call) stay small
#: against the GPU work; the compiled kernel holds no [pairs] temporaries, the eager one ~2.5 GiB.
CHUNK_PAIRS = {"cpu": 1 << 18, "cuda": 1 << 25}
#: Light samples per kernel call (the sample axis of a chunk).
SAMPLE_CHUNK = {"cpu": 256, "cuda": 1024}
#: Covered subsamples whose per-subsample inputs (position, frame, perturbed normal) are prepared
#: together; bounded, so that large bundles never hold per-subsample work arrays for the whole image.
TILE_SUBSAMPLES = {"cpu": 1 << 16, "cuda": 1 << 22}
#: compile=None compiles the kernel when a render evaluates at least this many pairs: the first
#: compilation costs ~5-25 s on this 2-core CPU (seconds once the on-disk cache is warm), eager
#: runs ~40 M pairs/s here, so below ~2e8 pairs compiling does not pay for a single render.
AUTO_COMPILE_PAIRS = 2e8
#: A compiled kernel specialises on sizes 0 and 1; padding chunks to multiples of this avoids
#: recompilation for tiny subsets (padding rows are dropped, padding samples never contribute).
COMPILE_PAD = 8
#: share_geometry=None shares the geometry work only with the eager kernel. Measured on this 2-core
#: Xeon, ssGeometry 2 / ssUV 4, 64 samples, make_room 101x135: eager 2.3x faster shared; compiled,
#: two runs disagreed (1.23x in one, 0.85x in `relight bench`'s same-run comparison; 2/8: 1.09x and
#: 0.90x; 1/4: 0.91x and 1.09x): the fused per-subsample kernel already keeps every temporary in
#: registers, and the unrolled members of a group add register pressure. `relight bench` reports
#: the ratio per run ("shared geometry work"); on CUDA it is unmeasured.
#: Shading-key entries cached per surface (an entry is [lights, pixels of the surface, 4] float32).
CACHE_ENTRIES = 3


@dataclass
class RenderStats:
    """What the last :meth:`Renderer.render` did. ``pairs``: (subsample, light sample) pairs the
    kernel evaluated; ``vis_pairs``: those of them in mixed pages (with a visibility lookup);
    ``skipped_subsample_lights``: (subsample, light) combinations skipped as occluded pages;
    ``recomputed``: surfaces whose pair work ran (others came from the cache); ``peak_bytes``:
    CUDA: torch.cuda.max_memory_allocated during the render; CPU: peak resident set size of the
    process during the render (VmHWM, Linux), ``work_bytes`` the part above the resident size at
    the start of the render (None where the platform cannot tell). ``max_chunk_pairs``: the largest
    (subsample x sample) block one kernel call evaluated (bounded by ``chunk_pairs``).
    ``threads``: torch's intra-op thread count during the render (:attr:`Renderer.threads`)."""

    mode: str = "direct"
    seconds: float = 0.0
    pairs: int = 0
    vis_pairs: int = 0
    skipped_subsample_lights: int = 0
    recomputed: list[str] = field(default_factory=list)
    peak_bytes: int | None = None
    work_bytes: int | None = None
    compiled: bool = False
    max_chunk_pairs: int = 0
    threads: int = 0


def _resolve_device(device: str | torch.device) -> torch.device:
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):  # torch's message lists every device type it knows
        raise ValueError(f"device {str(device)!r} is not supported; use 'cpu' or 'cuda'") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {str(device)!r} was requested but torch.cuda.is_available() is False "
                         f"(torch {torch.__version__}, no usable CUDA GPU or driver); use device 'cpu'")
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device {str(device)!r} is not supported; use 'cpu' or 'cuda'")
    return dev


@contextmanager
def _intra_op_threads(n: int):
    """torch's intra-op thread count set to ``n`` for the block, the caller's count restored after
    (torch.set_num_threads is process-wide)."""
    prev = torch.get_num_threads()
    if prev != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if prev != n:
            torch.set_num_threads(prev)


def _rss_status() -> dict[str, int]:
    out = {}
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(("VmHWM:", "VmRSS:")):
                    k, v = line.split(":", 1)
                    out[k] = int(v.split()[0]) * 1024
    except OSError:
        pass
    return out


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # resets VmHWM to the current RSS (Linux >= 4.0)
        return True
    except OSError:
        return False


class Renderer:
    """Loads a bundle once and renders Looks.

    Args:
        bundle: an opened :class:`relight.Bundle`, a bundle path (directory, bundle.usda or .usdz)
            or in-memory :class:`relight.BundleData`.
        device: ``"cpu"`` or ``"cuda"`` (ValueError when CUDA is asked for but absent).
        compile: use ``torch.compile`` for the pair kernel: True, False, or None = only when a
            render evaluates at least AUTO_COMPILE_PAIRS pairs. Falls back to eager (with a warning)
            where compilation fails.
        chunk_pairs, sample_chunk, tile_subsamples: work sizes (defaults per device type, above).
        cache_entries: shading-key entries kept per surface.
        validate: run the bundle validator (relight.validate) on bundles read from disk and refuse
            any with an error: a runtime is a reader and must refuse every invalid bundle, not only
            the defects it would trip over (costs about one more read of the bundle).
        share_geometry: where ssUV > ssGeometry, evaluate the geometry-only part of the pair work
            once per geometry subsample for all its R shading subsamples
            (:func:`relight.render.shading.pair_sums_grouped`); False: per shading subsample, as
            with equal rates (the same sums up to float32 rounding); None: share with the eager
            kernel only (see the comment on share_geometry=None at the top of this module).
        threads: torch intra-op threads while loading and rendering (set for each render, the
            caller's count restored after); None = the ``RELIGHT_NUM_THREADS`` environment variable,
            else ``OMP_NUM_THREADS``, else the usable physical cores less one, at least 1 and at most 8
            (:func:`relight.threads.choose_threads`).
            ValueError for a count that is not a whole number from 1 to 1024.

    Raises RelightError with the rule code for bundles it cannot render (RB-FEA-002 and the
    reader's codes) and for bad Looks (RB-LOOK-001..004).
    """

    def __init__(self, bundle: Bundle | MemoryBundle | BundleData | str | os.PathLike, device: str | torch.device = "cpu",
                 *, compile: bool | None = None, chunk_pairs: int | None = None, sample_chunk: int | None = None,
                 tile_subsamples: int | None = None, cache_entries: int = CACHE_ENTRIES, validate: bool = True,
                 share_geometry: bool | None = None, threads: int | None = None) -> None:
        self.device = _resolve_device(device)
        self.threads = choose_threads(threads)
        t0 = time.perf_counter()
        self.bundle = as_bundle(bundle)
        man = self.bundle.manifest
        require_features(man, SUPPORTED_FEATURES, RUNTIME_NAME)
        if validate and isinstance(self.bundle, Bundle):
            rep = validate_bundle(self.bundle.path, memory_limit=self.bundle.memory_limit)
            if not rep.ok:
                first = rep.errors[0]
                err = RelightError.from_finding(first)
                if len(rep.errors) > 1:
                    more = sorted({f.code for f in rep.errors[1:]})
                    err.args = (f"{first} (and {len(rep.errors) - 1} more error(s): {', '.join(more)})",)
                raise err
        self.manifest = man
        with _intra_op_threads(self.threads):
            self.scene: Scene = load_scene(self.bundle, self.device)
        kind = self.device.type
        self.chunk_pairs = int(chunk_pairs or CHUNK_PAIRS[kind])
        self.sample_chunk = int(sample_chunk or SAMPLE_CHUNK[kind])
        self.tile_subsamples = int(tile_subsamples or TILE_SUBSAMPLES[kind])
        if min(self.chunk_pairs, self.sample_chunk, self.tile_subsamples) < 1:
            raise ValueError("chunk_pairs, sample_chunk and tile_subsamples must be >= 1")
        self.cache_entries = max(1, int(cache_entries))
        self.use_compile = bool(compile) if compile is not None else self.scene.pairs_per_render() >= AUTO_COMPILE_PAIRS
        self._compiled: dict[bool, object] = {}
        # per light: centre and normal in float64 on the device (for the light-centred positions)
        self._light_frames = ([torch.tensor(l.center, dtype=torch.float64, device=self.device) for l in self.scene.lights],
                              [torch.tensor(l.normal, dtype=torch.float64, device=self.device) for l in self.scene.lights])
        self.share_geometry = share_geometry
        self._cache: dict[str, OrderedDict] = {s.name: OrderedDict() for s in self.scene.surfaces}
        self._textures: OrderedDict = OrderedDict()
        self._base_direct: torch.Tensor | None = None
        self._base_look: ResolvedLook | None = None
        self.stats = RenderStats()
        self.load_seconds = time.perf_counter() - t0

    # ------------------------------------------------------------------------------------------ API
    @property
    def loaded_bytes(self) -> int:
        """Bytes of the bundle data held on the device (G-buffers, samples, pages, pools, beauty)."""
        return self.scene.nbytes()

    def clear_cache(self) -> None:
        """Forget every cached per-surface sum and D(base): the next render does all pair work
        again (benchmarks time full renders this way). Decoded maps stay cached."""
        self._cache = {s.name: OrderedDict() for s in self.scene.surfaces}
        self._base_direct = None

    def base_look(self) -> ResolvedLook:
        """The bundle's base look (embedded in the manifest), or the default materials if none."""
        if self._base_look is None:
            doc = self.bundle.base_look if self.bundle.base_look is not None else {"relightLook": "1.0"}
            self._base_look = resolve_look(doc, self.manifest, None, "bundle.usda#baseLook")
        return self._base_look

    def resolve(self, look: LookLike, base_dir: str | os.PathLike | None = None) -> ResolvedLook:
        """A Look as a :class:`ResolvedLook`: None = the base look; a path = a look file (maps
        relative to its folder); a dict = a look document (maps relative to ``base_dir``, default
        the current directory)."""
        if look is None:
            return self.base_look()
        if isinstance(look, ResolvedLook):
            return look
        if isinstance(look, dict):
            return resolve_look(look, self.manifest, str(base_dir or os.getcwd()), "<look>")
        return load_look(look, self.manifest)

    def render(self, look: LookLike = None, mode: Mode = "direct", *, as_tensor: bool = False,
               base_dir: str | os.PathLike | None = None) -> np.ndarray | torch.Tensor:
        """Render a Look. ``mode``: ``direct`` (D(look), §13) or ``delta`` (beauty + D(look) -
        D(base); the bundle must declare composite:delta, else RB-BTY-003). Returns float32 [H, W, 3] (numpy, or a
        tensor on the renderer's device with ``as_tensor``). The Look is checked completely (all
        maps decoded) before any work, so a rejected Look changes nothing."""
        if mode not in ("direct", "delta"):
            raise ValueError(f"mode {mode!r} is not one of 'direct', 'delta'")
        if mode == "delta" and "composite:delta" not in self.manifest.features:
            raise RelightError("RB-BTY-003", Location(file="bundle.usda", pointer="/customLayerData/relight/features"),
                               detail=f"{getattr(self.bundle, 'path', 'this bundle')} declares {sorted(self.manifest.features)}")
        rl = self.resolve(look, base_dir)
        textures = self._textures_for(rl)
        if mode == "delta":
            base = self.base_look()
            textures.update(self._textures_for(base))
        stats = RenderStats(mode=mode, compiled=self.use_compile, threads=self.threads)
        self.stats = stats
        cuda = self.device.type == "cuda"
        if cuda:
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            mem0 = torch.cuda.memory_allocated(self.device)
        else:
            can_peak = _reset_peak_rss()
            mem0 = _rss_status().get("VmRSS")
        t0 = time.perf_counter()
        with torch.no_grad(), _intra_op_threads(self.threads):
            direct = self._direct(rl, textures, stats)
            if mode == "delta":
                if self._base_direct is None:
                    self._base_direct = self._direct(self.base_look(), textures, stats)
                # §13: the bracket first, by the same code for both terms
                img = self.scene.beauty + (direct - self._base_direct)
            else:
                img = direct
        if cuda:
            torch.cuda.synchronize(self.device)
        stats.seconds = time.perf_counter() - t0
        if cuda:
            stats.peak_bytes = int(torch.cuda.max_memory_allocated(self.device))
            stats.work_bytes = stats.peak_bytes - int(mem0)
        elif can_peak and mem0 is not None:
            st = _rss_status()
            stats.peak_bytes = st.get("VmHWM")
            stats.work_bytes = None if stats.peak_bytes is None else max(0, stats.peak_bytes - mem0)
        out = img.reshape(self.manifest.height, self.manifest.width, 3)
        if not bool(torch.isfinite(out).all()):  # RB-SHD-001: never return a non-finite image
            check_finite_image(out.cpu().numpy())
        return out if as_tensor else out.cpu().numpy()

    # ------------------------------------------------------------------------------ combination
    def _light_weights(self, rl: ResolvedLook) -> torch.Tensor:
        """float32 [L, 3]: (A/N) L_e times the Look's multipliers, divided by S^2 (the resolve)."""
        S2 = float(self.scene.rate ** 2)
        rows = []
        for l in self.scene.lights:
            ll = rl.lights.get(l.name)
            cm = np.asarray(ll.color_multiplier if ll else (1.0, 1.0, 1.0), np.float64)
            im = float(ll.intensity_multiplier) if ll else 1.0
            rows.append(l.weight * cm * im / S2)
        return torch.tensor(np.array(rows), dtype=torch.float32, device=self.device)

    def _direct(self, rl: ResolvedLook, textures: dict, stats: RenderStats) -> torch.Tensor:
        """D(look) (§12), float32 [H * W, 3]."""
        man = self.manifest
        img = torch.zeros(man.width * man.height, 3, dtype=torch.float32, device=self.device)
        E = self._light_weights(rl)
        for sd in self.scene.surfaces:
            if sd.count == 0:
                continue
            sl = rl.surfaces[sd.name]
            sums = self._surface_sums(sd, sl, textures, stats)  # [L, pixels, 4]
            mat = sl.material
            cA1, cA2, cB1, cB3 = combine_weights(mat.reflectivity, mat.r0, mat.shininess)
            spec = cA1 * sums[..., 0] + cA2 * sums[..., 1]  # [L, pixels]
            diff = cB1 * sums[..., 2] + cB3 * sums[..., 3]
            rho = torch.tensor(mat.base_color, dtype=torch.float32, device=self.device)
            contrib = spec.T @ E + (diff.T @ E) * rho
            img.index_add_(0, sd.pix, contrib)
        return img

    # --------------------------------------------------------------------------------- textures
    def _map_key(self, sl: SurfaceLook) -> tuple | None:
        path = sl.normal_map or sl.height_map
        if not path:
            return None
        kind = "normal" if sl.normal_map else "height"
        if sl.in_bundle:
            sig: tuple = ("bundle",)
        else:
            try:
                st = os.stat(path)
                sig = ("file", st.st_mtime_ns, st.st_size)
            except (OSError, ValueError):  # ValueError: a NUL byte (refused when the map is read)
                sig = ("missing",)
        return (kind, bool(sl.in_bundle), path, sig, float(sl.height_scale) if kind == "height" else None)

    def _textures_for(self, rl: ResolvedLook) -> dict:
        """Decode (or take from the cache) every map the Look binds; RB-LOOK-003 on the first that
        is missing or does not decode. Returns {map key: float32 [Ht, Wt, 3] on the device}."""
        out = {}
        for name, sl in rl.surfaces.items():
            key = self._map_key(sl)
            if key is None or key in out:
                continue
            if key in self._textures:
                self._textures.move_to_end(key)
                out[key] = self._textures[key]
                continue
            kind, in_bundle, path = key[0], key[1], key[2]
            where = Location(file=path, pointer=f"/surfaces/{name}/{'normalMap' if kind == 'normal' else 'heightMap'}")
            data = read_map_file(self.bundle, path, in_bundle, where)
            try:
                tex = load_normal_map(data, path) if kind == "normal" else load_height_map(data, path, key[4])
            except MapTooLarge as e:
                raise RelightError("RB-MEM-001", where, what=f"map {path} ({e.texels} texels)", need=e.need_bytes,
                                   limit=e.limit_bytes)
            except Exception as e:  # any decoder failure (OIIO, shape) is a map that does not decode
                raise RelightError("RB-LOOK-003", where, path=path, detail=f"does not decode: {e}")
            t = torch.from_numpy(np.ascontiguousarray(tex, np.float32)).to(self.device)
            self._textures[key] = t
            while len(self._textures) > 16:
                self._textures.popitem(last=False)
            out[key] = t
        return out

    # -------------------------------------------------------------------------------- pair work
    def _shading_key(self, sl: SurfaceLook) -> tuple:
        mk = self._map_key(sl)
        uvt = (tuple(map(float, sl.uv_scale)), float(sl.uv_rotation_deg), tuple(map(float, sl.uv_offset))) if mk else None
        return (float(sl.material.shininess), mk, uvt)

    def _surface_sums(self, sd: SurfaceData, sl: SurfaceLook, textures: dict, stats: RenderStats) -> torch.Tensor:
        key = self._shading_key(sl)
        cache = self._cache[sd.name]
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
        sums = self._compute_surface_sums(sd, sl, textures.get(key[1]) if key[1] else None, stats)
        stats.recomputed.append(sd.name)
        cache[key] = sums
        while len(cache) > self.cache_entries:
            cache.popitem(last=False)
        return sums

    def _kernel(self, grouped: bool):
        """The pair kernel (:func:`pair_sums`, or :func:`pair_sums_grouped` for groups), compiled
        on first use when ``use_compile``."""
        eager = pair_sums_grouped if grouped else pair_sums
        if not self.use_compile:
            return eager
        if grouped not in self._compiled:
            self._compiled[grouped] = torch.compile(eager, dynamic=True)
        return self._compiled[grouped]

    def _shares(self) -> bool:
        if self.share_geometry is not None:
            return bool(self.share_geometry)
        return not self.use_compile

    def _compute_surface_sums(self, sd: SurfaceData, sl: SurfaceLook, tex: torch.Tensor | None,
                              stats: RenderStats) -> torch.Tensor:
        """[L, pixels of sd, 4] float32: per pixel, the sums of :func:`pair_sums` over the pixel's
        covered subsamples of this surface (not yet divided by S^2).

        Tiles of subsamples, or where ssUV > ssGeometry and the work is shared (:meth:`_shares`)
        tiles of whole groups (a geometry subsample and its R shading subsamples on this surface,
        ``sd.groups``) whose geometry part is computed once (:func:`pair_sums_grouped`)."""
        dev = self.device
        acc = torch.zeros(len(self.scene.lights), sd.pix.shape[0], 4, dtype=torch.float32, device=dev)
        shin = torch.tensor(float(sl.material.shininess), dtype=torch.float32, device=dev)
        if sd.groups is not None and self._shares():
            groups = sd.groups
            R = int(groups.shape[1])
            Tg = max(1, self.tile_subsamples // R)
            for g0 in range(0, int(groups.shape[0]), Tg):
                gm = groups[g0:g0 + Tg]
                g = int(gm.shape[0])
                present = gm >= 0
                idx = torch.where(present, gm, gm[:, :1])  # absent members point at member 0 (masked below)
                first = gm[:, 0]
                x, Nh = sd.x[first], sd.Nh[first]
                xx = (x * x).sum(-1, keepdim=True)
                wo = -x * torch.rsqrt(xx)
                geo = torch.cat([Nh, wo, xx], dim=1)  # GEO_COLUMNS
                if tex is not None:
                    n = perturb_normals(tex, sd.uv[idx.reshape(-1)], Nh.repeat_interleave(R, 0),
                                        sd.Tp[first].repeat_interleave(R, 0), sl.uv_scale, sl.uv_rotation_deg,
                                        sl.uv_offset).reshape(g, R, 3)
                else:
                    n = Nh[:, None, :].expand(g, R, 3)
                nwo = (n * wo[:, None, :]).sum(-1, keepdim=True)
                mem = torch.cat([n, nwo, _inv_positive(nwo)], dim=2) * present[:, :, None]  # MEMBER_COLUMNS; absent: 0
                self._add_light_sums(acc, x, sd.page[first], sd.in_page[first], (geo, mem), sd.slot[idx],
                                     present.sum(1), None, True, shin, stats)
            return acc
        T = self.tile_subsamples
        one_per_pixel = sd.pix.shape[0] == sd.count  # every pixel holds one subsample: slot = index
        for c0 in range(0, sd.count, T):
            x, Nh = sd.x[c0:c0 + T], sd.Nh[c0:c0 + T]
            m = int(x.shape[0])
            common = torch.empty(m, 12, dtype=torch.float32, device=dev)  # SUB_COLUMNS
            if tex is not None:
                common[:, 0:3] = perturb_normals(tex, sd.uv[c0:c0 + T], Nh, sd.Tp[c0:c0 + T], sl.uv_scale,
                                                 sl.uv_rotation_deg, sl.uv_offset)
            else:
                common[:, 0:3] = Nh
            n = common[:, 0:3]
            common[:, 3:6] = Nh
            xx = (x * x).sum(-1, keepdim=True)
            common[:, 11:12] = xx
            wo = -x * torch.rsqrt(xx)
            common[:, 6:9] = wo
            nwo = (n * wo).sum(-1, keepdim=True)
            common[:, 9:10] = nwo
            common[:, 10:11] = _inv_positive(nwo)
            self._add_light_sums(acc, x, sd.page[c0:c0 + T], sd.in_page[c0:c0 + T], (common,), sd.slot[c0:c0 + T],
                                 None, slice(c0, c0 + m) if one_per_pixel else None, False, shin, stats)
        return acc

    def _add_light_sums(self, acc: torch.Tensor, x: torch.Tensor, page: torch.Tensor, in_page: torch.Tensor,
                        rows: tuple[torch.Tensor, ...], slots: torch.Tensor, per_row: torch.Tensor | None,
                        whole: slice | None, grouped: bool, shin: torch.Tensor, stats: RenderStats) -> None:
        """Add every light's sums for one tile of m rows to ``acc`` [L, pixels, 4].

        ``x``: float32 [m, 3] positions; ``page``, ``in_page``: int32 [m]; ``rows``: the kernel's
        per-row inputs after ``xl`` (a row is a subsample, or with ``grouped`` a geometry subsample
        and its members); ``slots``: int64 [m] or [m, R] pixel slot of each member; ``per_row``:
        int64 [m] present members per row (None: one each); ``whole``: the slice of ``acc`` that
        the tile's rows fill in order (one subsample per pixel), or None."""
        P = self.manifest.page_size
        m = int(x.shape[0])
        total = m if per_row is None else int(per_row.sum())
        x64 = x.to(torch.float64)
        for li, (light, c_l, n_l) in enumerate(zip(self.scene.lights, *self._light_frames)):
            cls = light.page_class[page]
            is_lit = cls == PAGE_LIT
            is_mixed = cls == PAGE_MIXED
            n_lit, n_mixed = int(is_lit.sum()), int(is_mixed.sum())
            if n_lit + n_mixed == 0:
                stats.skipped_subsample_lights += total
                continue  # every page occluded for this light: no light work (§15.7)
            xp64 = x64 - c_l  # light-centred, float64 then rounded (§15.1)
            xl_all = torch.cat([xp64, (xp64 @ n_l)[:, None]], dim=1).to(torch.float32)  # LIGHT_COLUMNS
            done = 0
            for count, mask, with_vis in ((n_lit, is_lit, False), (n_mixed, is_mixed, True)):
                if count == 0:
                    continue
                if count == m:  # the whole tile: no gather
                    xl, rs, sl_idx, pg, ip, members = xl_all, rows, slots, page, in_page, total
                else:
                    sel = torch.nonzero(mask).squeeze(1)
                    xl, rs, sl_idx, pg, ip = xl_all[sel], tuple(r[sel] for r in rows), slots[sel], page[sel], in_page[sel]
                    members = count if per_row is None else int(per_row[sel].sum())
                done += members
                words = None
                if with_vis:  # mixed pages: the pool words (bundle.md §9.3 addressing)
                    words = light.pool[light.page_index[pg.long()] * (P * P) + ip.long()]
                sums = self._light_sums(grouped, xl, rs, light.samples, shin, words, members, stats)
                if count == m and whole is not None:  # slots in order: a plain add
                    acc[li, whole] += sums
                else:
                    acc[li].index_add_(0, sl_idx.reshape(-1), sums.reshape(-1, 4))
            stats.skipped_subsample_lights += total - done

    def _light_sums(self, grouped: bool, xl: torch.Tensor, rows: tuple[torch.Tensor, ...], samples: torch.Tensor,
                    shin: torch.Tensor, words: torch.Tensor | None, members: int, stats: RenderStats) -> torch.Tensor:
        """Sums over all samples of one light for m rows: ``xl`` [m, 4], ``rows`` as the kernel
        takes them after ``xl``; ``words``: int32 [m, K] pool words (mixed pages) or None (lit
        pages); ``members``: shading subsamples in the rows (for the pair counts). Returns [m, 4],
        or [m, R, 4] for groups. Chunks of at most chunk_pairs (subsample, sample) pairs."""
        m = int(xl.shape[0])
        R = int(rows[-1].shape[1]) if grouped else 1
        n = int(samples.shape[1])
        ks = min(n, self.sample_chunk, self.chunk_pairs)
        mc = max(1, self.chunk_pairs // (ks * R))
        out = torch.zeros((m, R, 4) if grouped else (m, 4), dtype=torch.float32, device=xl.device)
        kernel = self._kernel(grouped)
        for k0 in range(0, n, ks):
            k1 = min(n, k0 + ks)
            smp = samples[:, k0:k1]
            kk = torch.arange(k0, k1, device=xl.device, dtype=torch.int32) if words is not None else None
            for m0 in range(0, m, mc):
                m1 = min(m, m0 + mc)
                w = None if words is None else words[m0:m1]
                out[m0:m1] += self._call(grouped, kernel, xl[m0:m1], tuple(r[m0:m1] for r in rows), smp, shin, w, kk)
                stats.max_chunk_pairs = max(stats.max_chunk_pairs, (m1 - m0) * R * (k1 - k0))
        stats.pairs += members * n
        if words is not None:
            stats.vis_pairs += members * n
        return out

    def _call(self, grouped: bool, kernel, xl: torch.Tensor, rows: tuple[torch.Tensor, ...], smp: torch.Tensor,
              shin: torch.Tensor, words: torch.Tensor | None, bits: torch.Tensor | None) -> torch.Tensor:
        eager = pair_sums_grouped if grouped else pair_sums
        if kernel is eager:
            return eager(xl, *rows, smp, shin, words, bits)
        m, k = int(xl.shape[0]), int(smp.shape[1])
        pm, pk = -m % COMPILE_PAD, -k % COMPILE_PAD
        ins = (xl, *rows)
        if pm:
            ins = tuple(torch.cat([t, t[:1].expand(pm, *t.shape[1:])], dim=0) for t in ins)
        if pk:
            pad = smp[:, :1].expand(-1, pk).clone()
            pad[4] = math.inf  # n_l . (y - c_l) = +inf: cos_l < 0, never contributes
            smp = torch.cat([smp, pad], dim=1)
        if words is not None:
            if pm:
                words = torch.cat([words, words[:1].expand(pm, -1)], dim=0)
            if words.shape[1] < 2:  # a size-1 axis would specialise the compiled kernel
                words = torch.cat([words, torch.zeros_like(words)], dim=1)
        if bits is not None and pk:
            bits = torch.cat([bits, bits[:1].expand(pk)])
        # The column / row counts (and a group's R) are constants of the layout; marking them
        # static keeps dynamo from equating them with a chunk size that happens to be equal.
        for t in ins:
            for dim in range(1, t.dim()):
                torch._dynamo.mark_static(t, dim)
        torch._dynamo.mark_static(smp, 0)
        try:
            out = kernel(*ins, smp, shin, words, bits)
        except Exception as e:  # compilation needs a C++ compiler (CPU) or triton (CUDA)
            warnings.warn(f"torch.compile failed ({type(e).__name__}: {e}); using the eager kernel", RuntimeWarning)
            self.use_compile = False
            self.stats.compiled = False
            return eager(*(t[:m] for t in ins), smp[:, :k], shin, None if words is None else words[:m],
                         None if bits is None else bits[:k])
        return out[:m]


def _inv_positive(v: torch.Tensor) -> torch.Tensor:
    """1 / v where v > 0, else 0 (the ``inv_nwo`` column: f_spec = 0 where n.w_o <= 0, §10)."""
    pos = v > 0
    return torch.where(pos, 1.0 / torch.where(pos, v, torch.ones_like(v)), torch.zeros_like(v))
