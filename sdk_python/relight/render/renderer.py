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
reflectivity, R0 and light multipliers never need it. ``delta`` mode keeps D(base) as an image;
on a bundle declaring composite:indirect it adds Dind, the stored indirect light re-shaded with the
Look's albedos (spec/indirect.md, :mod:`relight.render.indirect`).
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

from relight.errors import InvalidRequest, Location, RelightError
from relight.features import require_features
from relight.format import FEATURES
from relight.look import ResolvedLook, SurfaceLook, load_look, read_map_file, resolve_look
from relight.limits import check_finite_image
from relight.maps import MapTooLarge, load_height_map, load_normal_map
from relight.model import BundleData, PAGE_LIT, PAGE_MIXED
from relight.reader import Bundle
from relight.reshading import read_indirect
from relight.threads import choose_threads
from relight.validate import validate as validate_bundle

from .energy import AlbedoTensors, diffuse_keep, with_keep_columns
from .indirect import IndirectShading
from .scene import MemoryBundle, Scene, SurfaceData, as_bundle, load_scene
from .shading import combine_weights, pair_sums, pair_sums_grouped, pair_sums_ratio, perturb_normals

__all__ = ["Renderer", "RenderStats", "SUPPORTED_FEATURES", "RUNTIME_NAME", "LookLike", "Mode", "ESTIMATORS",
           "InvalidRequest"]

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
#: Shading-key entries cached per surface (an entry is [lights, pixels of the surface, 6] float32).
CACHE_ENTRIES = 3
#: The estimators a render request may choose (spec/analytic.md): "mc" = shading.md §11 (the
#: default), "analytic" = closed-form unshadowed light with ratio-estimated shadows.
ESTIMATORS = ("mc", "analytic")
#: compile=None compiles the analytic kernels when a render evaluates at least this many (cell, light)
#: rows: compiling them costs ~60-90 s cold on the loaded 2-core CPU (a few seconds from inductor's
#: on-disk cache) and saves ~3.5 us per row of a rect light (eager ~5 us, compiled ~1.5 us, same
#: conditions), so a single cold render breaks even near 2e7 rows.
AUTO_COMPILE_ANALYTIC_ROWS = 2e7
#: (subsample, sample) pairs per eager call of the ratio kernel (mixed pages of the analytic
#: estimator): its ~10 live float32 temporaries of this many elements stay below ~200 MB (the
#: issue's GPU memory target for the big scene is 0.4 GB); the compiled kernel holds none.
RATIO_EAGER_PAIRS = 1 << 22
#: Shading cells (rows) per analytic tile. A row's polygon work lives in [rows, segments] float32
#: temporaries (segments <= K + 3 = 35 for a disc); 2^12 rows keep each below 0.6 MB, in the L2
#: cache of this machine's cores; CUDA: 2^16 rows (~9 MB per temporary) bound the memory of the
#: eager kernels to some 100 MB (the issue's target for the big scene is 0.4 GB).
ANALYTIC_TILE = {"cpu": 1 << 12, "cuda": 1 << 16}
#: ... with the compiled kernels on CPU: they hold no [rows, segments] temporaries, and each call
#: costs ~1 ms of guard and wrapper overhead (measured, CPU time), so tiles of 2^15 rows.
ANALYTIC_TILE_COMPILED_CPU = 1 << 15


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
    #: delta mode added Dind, the re-shaded indirect light (spec/indirect.md)
    indirect: bool = False
    #: the estimator, prefiltering and shading rate of the render (Renderer's arguments)
    estimator: str = "mc"
    prefilter: bool = False
    shading_rate: int = 0
    #: analytic estimator: (shading cell, light) rows evaluated in closed form, and those of them
    #: in mixed pages, which also ran the sample loop of the ratio estimator
    analytic_rows: int = 0
    ratio_rows: int = 0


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
        indirect: re-shade the stored indirect light in delta mode (spec/indirect.md): None = when
            the bundle declares composite:indirect; False = never (the indirect data is not
            loaded; delta mode as spec 1.0); True = require it (ValueError if not declared).
        estimator: ``"mc"`` (shading.md §11, the default) or ``"analytic"`` (spec/analytic.md:
            closed-form unshadowed light per light, LTC for the specular lobe, shadows by the ratio
            estimator over the stored samples of mixed pages; :mod:`relight.render.analytic`).
        prefilter: normal-map prefiltering (mip pyramid, footprint from the neighbouring UV
            subsamples, trilinear lookup, Toksvig's s'; :mod:`relight.render.prefilter`), with
            either estimator. False: §5's bilinear lookup and s unchanged.
        shading_rate: k shading cells per pixel side, k dividing S = max(ssGeometry, ssUV); each
            cell is shaded once at its representative subsample and weighted by its coverage
            (:func:`relight.render.prefilter.shading_cells`). None = S: every subsample (1.0).
            ``estimator="mc"``, ``prefilter=False``, ``shading_rate=None`` is spec 1.0 exactly.
            An estimator or prefilter value of the wrong kind is a ValueError; a shading rate that
            is not a divisor of S an :class:`InvalidRequest` (a ValueError).

    Raises RelightError with the rule code for bundles it cannot render (RB-FEA-002 and the
    reader's codes) and for bad Looks (RB-LOOK-001..004).
    """

    def __init__(self, bundle: Bundle | MemoryBundle | BundleData | str | os.PathLike, device: str | torch.device = "cpu",
                 *, compile: bool | None = None, chunk_pairs: int | None = None, sample_chunk: int | None = None,
                 tile_subsamples: int | None = None, cache_entries: int = CACHE_ENTRIES, validate: bool = True,
                 share_geometry: bool | None = None, threads: int | None = None,
                 indirect: bool | None = None, estimator: str = "mc", prefilter: bool = False,
                 shading_rate: int | None = None) -> None:
        self.device = _resolve_device(device)
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator {estimator!r} is not one of {', '.join(map(repr, ESTIMATORS))}")
        if not isinstance(prefilter, bool):
            raise ValueError(f"prefilter {prefilter!r} must be True or False")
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
        self.indirect: IndirectShading | None = None
        declared = "composite:indirect" in man.features
        if indirect and not declared:
            raise ValueError(f"indirect=True: {getattr(self.bundle, 'path', 'this bundle')} does not declare "
                             f"composite:indirect (it declares {sorted(man.features)}); bake it with indirect data "
                             "or pass indirect=None")
        if declared and indirect is not False:
            with _intra_op_threads(self.threads):
                self.indirect = IndirectShading(read_indirect(self.bundle), self.scene)
        kind = self.device.type
        self.chunk_pairs = int(chunk_pairs or CHUNK_PAIRS[kind])
        self.sample_chunk = int(sample_chunk or SAMPLE_CHUNK[kind])
        self.tile_subsamples = int(tile_subsamples or TILE_SUBSAMPLES[kind])
        if min(self.chunk_pairs, self.sample_chunk, self.tile_subsamples) < 1:
            raise ValueError("chunk_pairs, sample_chunk and tile_subsamples must be >= 1")
        self.cache_entries = max(1, int(cache_entries))
        self.use_compile = bool(compile) if compile is not None else self.scene.pairs_per_render() >= AUTO_COMPILE_PAIRS
        self._compiled: dict[bool, object] = {}
        if compile is None and estimator == "analytic":
            rows = sum(s.count for s in self.scene.surfaces) * len(self.scene.lights)
            k = shading_rate if isinstance(shading_rate, int) and shading_rate > 0 else self.scene.rate
            self.use_compile = rows * (k / self.scene.rate) ** 2 >= AUTO_COMPILE_ANALYTIC_ROWS
        # per light: centre and normal in float64 on the device (for the light-centred positions)
        self._light_frames = ([torch.tensor(l.center, dtype=torch.float64, device=self.device) for l in self.scene.lights],
                              [torch.tensor(l.normal, dtype=torch.float64, device=self.device) for l in self.scene.lights])
        self.share_geometry = share_geometry
        self._cache: dict[str, OrderedDict] = {s.name: OrderedDict() for s in self.scene.surfaces}
        self._textures: OrderedDict = OrderedDict()
        self._base_direct: torch.Tensor | None = None
        self._base_look: ResolvedLook | None = None
        self._estimator = estimator
        self._prefilter = prefilter
        self._shading_rate = _check_shading_rate(shading_rate, self.scene.rate, man.ss_geometry, man.ss_uv)
        self._cells: dict[str, object] = {}
        self._pyramids: OrderedDict = OrderedDict()
        self._analytic = None  # per-light polygons, L_e and the LTC table, made on first use
        self._albedo: AlbedoTensors | None = None  # energy compensation's E1/E5 table, made on first use
        self.stats = RenderStats()
        self.load_seconds = time.perf_counter() - t0

    @property
    def estimator(self) -> str:
        """"mc" or "analytic" (fixed at construction)."""
        return self._estimator

    @property
    def prefilter(self) -> bool:
        """Whether normal maps are prefiltered (fixed at construction)."""
        return self._prefilter

    @property
    def shading_rate(self) -> int:
        """k, the shading cells per pixel side (S when constructed with None)."""
        return self._shading_rate

    # ------------------------------------------------------------------------------------------ API
    @property
    def loaded_bytes(self) -> int:
        """Bytes of the bundle data held on the device (G-buffers, samples, pages, pools, beauty,
        indirect terms)."""
        return self.scene.nbytes() + (self.indirect.nbytes() if self.indirect is not None else 0)

    def clear_cache(self) -> None:
        """Forget every cached per-surface sum and D(base): the next render does all pair work
        again (benchmarks time full renders this way). Decoded maps stay cached."""
        self._cache = {s.name: OrderedDict() for s in self.scene.surfaces}
        self._base_direct = None
        if self.indirect is not None:
            self.indirect.clear_cache()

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
               base_dir: str | os.PathLike | None = None, indirect: bool | None = None) -> np.ndarray | torch.Tensor:
        """Render a Look. ``mode``: ``direct`` (D(look), §13) or ``delta`` (beauty + D(look) -
        D(base); the bundle must declare composite:delta, else RB-BTY-003). Returns float32 [H, W, 3] (numpy, or a
        tensor on the renderer's device with ``as_tensor``). The Look is checked completely (all
        maps decoded) before any work, so a rejected Look changes nothing.

        ``indirect`` (delta mode): None = add Dind, the re-shaded indirect light (spec/indirect.md),
        whenever the renderer holds indirect data (the bundle declares composite:indirect and the
        renderer was not made with indirect=False): I = beauty + ((D(look) - D(base)) + Dind);
        False = not this time (spec 1.0's delta, for comparison); True = require it (ValueError
        where the renderer holds none)."""
        if mode not in ("direct", "delta"):
            raise ValueError(f"mode {mode!r} is not one of 'direct', 'delta'")
        if indirect and self.indirect is None:
            raise ValueError("indirect=True: this renderer holds no indirect data (the bundle does not declare "
                             "composite:indirect, or the renderer was made with indirect=False)")
        use_indirect = mode == "delta" and self.indirect is not None and indirect is not False
        if mode == "delta" and "composite:delta" not in self.manifest.features:
            raise RelightError("RB-BTY-003", Location(file="bundle.usda", pointer="/customLayerData/relight/features"),
                               detail=f"{getattr(self.bundle, 'path', 'this bundle')} declares {sorted(self.manifest.features)}")
        rl = self.resolve(look, base_dir)
        textures = self._textures_for(rl)
        if mode == "delta":
            base = self.base_look()
            textures.update(self._textures_for(base))
        stats = RenderStats(mode=mode, compiled=self.use_compile, threads=self.threads, indirect=use_indirect,
                            estimator=self.estimator, prefilter=self.prefilter, shading_rate=self.shading_rate)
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
                change = direct - self._base_direct
                if use_indirect:  # indirect.md: the whole change first, then added to the beauty
                    change = change + self.indirect.dind(rl, self.base_look())
                img = self.scene.beauty + change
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
        """float32 [L, 3]: (A/N) L_e times the Look's multipliers, divided by S^2 (the resolve);
        the analytic estimator's sums are integrals, so there L_e replaces (A/N) L_e."""
        S2 = float(self.scene.rate ** 2)
        rows = []
        for i, l in enumerate(self.scene.lights):
            ll = rl.lights.get(l.name)
            cm = np.asarray(ll.color_multiplier if ll else (1.0, 1.0, 1.0), np.float64)
            im = float(ll.intensity_multiplier) if ll else 1.0
            w = self._analytic_state().radiance[i] if self.estimator == "analytic" else l.weight
            rows.append(w * cm * im / S2)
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
            sums = self._surface_sums(sd, sl, textures, stats)  # [L, pixels, 6], energy.SUM_COLUMNS
            mat = sl.material
            cA1, cA2, cB1, cB3 = combine_weights(mat.reflectivity, mat.r0, mat.shininess)
            spec = cA1 * sums[..., 0] + cA2 * sums[..., 1]  # [L, pixels]
            if mat.energy_compensation:  # §10.2: rho/pi ((1 - r) B1 + r (R0 K1 + (1 - R0) K5))
                cK1, cK5 = mat.reflectivity * mat.r0 / math.pi, mat.reflectivity * (1.0 - mat.r0) / math.pi
                diff = cB1 * sums[..., 2] + cK1 * sums[..., 4] + cK5 * sums[..., 5]
            else:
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
        return (float(sl.material.shininess), mk, uvt, self.estimator, self.prefilter, self.shading_rate)

    def _surface_sums(self, sd: SurfaceData, sl: SurfaceLook, textures: dict, stats: RenderStats) -> torch.Tensor:
        key = self._shading_key(sl)
        cache = self._cache[sd.name]
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
        tex = textures.get(key[1]) if key[1] else None
        if self.estimator == "mc" and not self.prefilter and self.shading_rate == self.scene.rate:
            sums = self._compute_surface_sums(sd, sl, tex, stats)  # spec 1.0 §11, every subsample
        else:
            sums = self._compute_cell_sums(sd, sl, tex, key[1], stats)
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
        """[L, pixels of sd, 6] float32: per pixel, the sums of :func:`pair_sums` over the pixel's
        covered subsamples of this surface (not yet divided by S^2), and the compensated-diffuse
        products K1, K5 of :mod:`relight.render.energy` (columns :data:`energy.SUM_COLUMNS`).

        Tiles of subsamples, or where ssUV > ssGeometry and the work is shared (:meth:`_shares`)
        tiles of whole groups (a geometry subsample and its R shading subsamples on this surface,
        ``sd.groups``) whose geometry part is computed once (:func:`pair_sums_grouped`)."""
        dev = self.device
        acc = torch.zeros(len(self.scene.lights), sd.pix.shape[0], 6, dtype=torch.float32, device=dev)
        shin = torch.tensor(float(sl.material.shininess), dtype=torch.float32, device=dev)
        albedo = self._albedo_tensors()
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
                                     present.sum(1), None, True, shin, stats, diffuse_keep(albedo, shin, nwo))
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
                                 None, slice(c0, c0 + m) if one_per_pixel else None, False, shin, stats,
                                 diffuse_keep(albedo, shin, nwo))
        return acc

    def _add_light_sums(self, acc: torch.Tensor, x: torch.Tensor, page: torch.Tensor, in_page: torch.Tensor,
                        rows: tuple[torch.Tensor, ...], slots: torch.Tensor, per_row: torch.Tensor | None,
                        whole: slice | None, grouped: bool, shin: torch.Tensor, stats: RenderStats,
                        keep: torch.Tensor) -> None:
        """Add every light's sums for one tile of m rows to ``acc`` [L, pixels, 6] (the kernel's four
        and K1, K5 = ``keep`` * B1, ``keep`` float32 [m, 2] or [m, R, 2] from :func:`energy.diffuse_keep`).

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
                    xl, rs, sl_idx, pg, ip, members, kp = xl_all, rows, slots, page, in_page, total, keep
                else:
                    sel = torch.nonzero(mask).squeeze(1)
                    xl, rs, sl_idx, pg, ip = xl_all[sel], tuple(r[sel] for r in rows), slots[sel], page[sel], in_page[sel]
                    members = count if per_row is None else int(per_row[sel].sum())
                    kp = keep[sel]
                done += members
                words = None
                if with_vis:  # mixed pages: the pool words (bundle.md §9.3 addressing)
                    words = light.pool[light.page_index[pg.long()] * (P * P) + ip.long()]
                sums = with_keep_columns(self._light_sums(grouped, xl, rs, light.samples, shin, words, members, stats), kp)
                if count == m and whole is not None:  # slots in order: a plain add
                    acc[li, whole] += sums
                else:
                    acc[li].index_add_(0, sl_idx.reshape(-1), sums.reshape(-1, 6))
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
                sh = shin if shin.dim() == 0 else shin[m0:m1]  # a per-row s' (prefiltering) is [m, 1]
                out[m0:m1] += self._call(grouped, kernel, xl[m0:m1], tuple(r[m0:m1] for r in rows), smp, sh, w, kk)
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
            if shin.dim() > 0:
                shin = torch.cat([shin, shin[:1].expand(pm, 1)], dim=0)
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
            return eager(*(t[:m] for t in ins), smp[:, :k], shin if shin.dim() == 0 else shin[:m],
                         None if words is None else words[:m], None if bits is None else bits[:k])
        return out[:m]


    def _albedo_tensors(self) -> AlbedoTensors:
        """The E1/E5 table of energy compensation (§10.2) on the device; made once."""
        if self._albedo is None:
            self._albedo = AlbedoTensors.from_table(None, self.device)
        return self._albedo

    # ------------------------------------------------- shading cells, prefiltering, analytic estimator
    def _analytic_state(self) -> "_AnalyticState":
        """Per light the polygon and L_e (float64 [3]), and the LTC table on the device; made once."""
        if self._analytic is None:
            from .analytic import LtcTensors, light_polygon
            from .scene import light_geometry

            man = self.manifest
            lights = sorted(man.lights, key=lambda l: l.index)
            polys = [light_polygon(l.shape, l.radius, l.width, l.height, l.transform, self.device) for l in lights]
            radiance = [np.asarray(light_geometry(l, man.camera.position)["le"], np.float64) for l in lights]
            self._analytic = _AnalyticState(polys, radiance, LtcTensors.from_table(None, self.device))
        return self._analytic

    def _analytic_kernels(self) -> tuple | None:
        """(plain_integrals, polygon_integrals, pair_sums_ratio) compiled (torch.compile, dynamic
        shapes) when ``use_compile``, else None (eager)."""
        if not self.use_compile:
            return None
        if "analytic" not in self._compiled:
            from .analytic import plain_integrals, polygon_integrals

            self._compiled["analytic"] = tuple(torch.compile(f, dynamic=True)
                                               for f in (plain_integrals, polygon_integrals, pair_sums_ratio))
        return self._compiled["analytic"]

    def _prefilter_kernel(self, bilinear: bool = False):
        """relight.render.prefilter.prefilter_rows (or bilinear_rows), compiled when ``use_compile``."""
        from .prefilter import bilinear_rows, prefilter_rows

        fn, key = (bilinear_rows, "bilinear") if bilinear else (prefilter_rows, "prefilter")
        if not self.use_compile:
            return fn
        if key not in self._compiled:
            self._compiled[key] = torch.compile(fn, dynamic=True)
        return self._compiled[key]

    def _cell_data(self, sd: SurfaceData) -> "_CellData":
        """The surface's shading cells at this renderer's shading rate (representatives, weights) and,
        with prefiltering, the representatives' neighbouring UV subsamples; made once per surface."""
        cd = self._cells.get(sd.name)
        if cd is None:
            from .prefilter import shading_cells, uv_neighbours

            man = self.manifest
            S, k = self.scene.rate, self.shading_rate
            subs = sd.subs.cpu().numpy()
            rep, count = shading_cells(subs, man.width, S, k)
            nb = ok = None
            if self.prefilter:
                uvb = self.bundle.uv()
                nb_, ok_ = uv_neighbours(subs[rep], man.width, S, man.ss_uv, np.asarray(uvb.uv, np.float32),
                                         np.asarray(uvb.surface_id), sd.surface_id)
                nb = torch.from_numpy(nb_).to(self.device)
                ok = torch.from_numpy(ok_).to(self.device)
            dev = self.device
            cd = _CellData(torch.from_numpy(rep).to(dev), torch.from_numpy(count).to(dev, torch.float32)[:, None], nb, ok)
            self._cells[sd.name] = cd
        return cd

    def _pyramid_for(self, map_key: tuple, tex: torch.Tensor, levels: int | None = None):
        """The mip pyramid of a decoded map (relight.render.prefilter.mip_pyramid; ``levels``: at most
        that many), cached like the maps."""
        from .prefilter import mip_pyramid

        key = (map_key, levels)
        if key in self._pyramids:
            self._pyramids.move_to_end(key)
            return self._pyramids[key]
        pyr = mip_pyramid(tex, levels)
        self._pyramids[key] = pyr
        while len(self._pyramids) > 4:
            self._pyramids.popitem(last=False)
        return pyr

    def _compute_cell_sums(self, sd: SurfaceData, sl: SurfaceLook, tex: torch.Tensor | None, map_key: tuple | None,
                           stats: RenderStats) -> torch.Tensor:
        """[L, pixels of sd, 6] float32 like :meth:`_compute_surface_sums`, for shading cells, with
        prefiltering and with either estimator: per cell its representative's sums times the
        cell's coverage count. mc: :func:`pair_sums` (with Toksvig's s', the A sums scaled by
        (s' + 2)/(s + 2) so that combine_weights(s) holds); analytic: :func:`analytic_sums`, times
        the ratio estimator's (R_s, R_s, R_d, R_d) in mixed pages."""
        from .analytic import analytic_sums, ratio_factors
        from .prefilter import uv_transform_tensor

        dev = self.device
        cd = self._cell_data(sd)
        s_mat = float(sl.material.shininess)
        shin0 = torch.tensor(s_mat, dtype=torch.float32, device=dev)
        analytic = self.estimator == "analytic"
        st = self._analytic_state() if analytic else None
        pyr = self._pyramid_for(map_key, tex) if (tex is not None and self.prefilter) else None
        # without prefiltering the compiled path looks the map up with bilinear_rows (level 0 only)
        lvl0 = self._pyramid_for(map_key, tex, levels=1) if (tex is not None and pyr is None and self.use_compile) else None
        uvt = uv_transform_tensor(sl.uv_scale, sl.uv_rotation_deg, sl.uv_offset, dev) if tex is not None else None
        shin64 = torch.tensor(s_mat, dtype=torch.float64, device=dev)
        acc = torch.zeros(len(self.scene.lights), sd.pix.shape[0], 6, dtype=torch.float32, device=dev)
        albedo = self._albedo_tensors()
        n_cells = int(cd.rep.shape[0])
        if not analytic:
            T = self.tile_subsamples
        elif self.use_compile and dev.type == "cpu":
            T = ANALYTIC_TILE_COMPILED_CPU
        else:
            T = ANALYTIC_TILE[dev.type]
        P = self.manifest.page_size
        cell = (self.scene.rate // self.shading_rate) * self.manifest.ss_uv / self.scene.rate  # in UV subsamples
        for c0 in range(0, n_cells, T):
            idx = cd.rep[c0:c0 + T]
            m = int(idx.shape[0])
            x, Nh, Tp, uv = sd.x[idx], sd.Nh[idx], sd.Tp[idx], sd.uv[idx]
            shin = shin0
            if tex is None:
                n = Nh
            elif pyr is not None:
                pf = self._prefilter_kernel()
                n, shin = pf(pyr.texels, pyr.width, pyr.height, pyr.offset, uv, cd.nb[c0:c0 + T], cd.nb_ok[c0:c0 + T],
                             uvt, Nh, Tp, shin64, int(tex.shape[1]), int(tex.shape[0]), cell)
            elif lvl0 is not None:
                n = self._prefilter_kernel(bilinear=True)(lvl0.texels, lvl0.width, lvl0.height, lvl0.offset, uv, uvt,
                                                          Nh, Tp)
            else:
                n = perturb_normals(tex, uv, Nh, Tp, sl.uv_scale, sl.uv_rotation_deg, sl.uv_offset)
            xx = (x * x).sum(-1, keepdim=True)
            wo = -x * torch.rsqrt(xx)
            nwo = (n * wo).sum(-1, keepdim=True)
            common = torch.cat([n, Nh, wo, nwo, _inv_positive(nwo), xx], dim=1)  # SUB_COLUMNS
            weight = cd.count[c0:c0 + T]
            if not analytic and shin.dim() > 0:  # mc with s': A sums at s', weighted for combine_weights(s)
                spec_scale = (shin + 2.0) / (s_mat + 2.0)
                wsum = torch.cat([weight * spec_scale, weight * spec_scale, weight, weight, weight, weight], dim=1)
            else:
                wsum = weight
            keep = diffuse_keep(albedo, shin, nwo)  # §10.2 at the lobe the cell uses (s' with prefiltering)
            page, in_page, slots = sd.page[idx], sd.in_page[idx], sd.slot[idx]
            x64 = x.to(torch.float64)
            for li, (light, c_l, n_l) in enumerate(zip(self.scene.lights, *self._light_frames)):
                cls = light.page_class[page]
                is_mixed = cls == PAGE_MIXED
                use = (cls == PAGE_LIT) | is_mixed
                n_use = int(use.sum())
                stats.skipped_subsample_lights += m - n_use
                if n_use == 0:
                    continue  # every page occluded for this light (§15.7)
                sel = None if n_use == m else torch.nonzero(use).squeeze(1)

                def take(t: torch.Tensor) -> torch.Tensor:
                    return t if sel is None or t.dim() == 0 else t[sel]

                xp64 = take(x64) - c_l
                # n_l.(x - c_l) component by component: a matrix product's rounding may depend on
                # how many rows it sees, and a row's result must not depend on the other rows
                nlx = xp64[:, 0:1] * n_l[0] + xp64[:, 1:2] * n_l[1] + xp64[:, 2:3] * n_l[2]
                xl64 = torch.cat([xp64, nlx], dim=1)
                xl = xl64.to(torch.float32)  # LIGHT_COLUMNS
                sub_, shin_, mixed = take(common), take(shin), take(is_mixed)
                pg, ip = take(page), take(in_page)
                n_mixed = int(mixed.sum())
                if analytic:
                    kern = self._analytic_kernels()
                    try:
                        sums = analytic_sums(st.polygons[li], xl, sub_, shin_, s_mat, st.ltc,
                                             None if kern is None else kern[:2], pad=COMPILE_PAD if kern else 1,
                                             xl64=xl64)
                    except Exception as e:  # compilation needs a C++ compiler (CPU) or triton (CUDA)
                        if kern is None:
                            raise
                        warnings.warn(f"torch.compile failed ({type(e).__name__}: {e}); using the eager kernels",
                                      RuntimeWarning)
                        self.use_compile = False
                        stats.compiled = False
                        sums = analytic_sums(st.polygons[li], xl, sub_, shin_, s_mat, st.ltc, xl64=xl64)
                    stats.analytic_rows += n_use
                    if n_mixed:
                        msel = torch.nonzero(mixed).squeeze(1)
                        words = light.pool[light.page_index[pg[msel].long()] * (P * P) + ip[msel].long()]
                        ratio = self._ratio_sums(xl[msel], sub_[msel], light.samples,
                                                 shin_ if shin_.dim() == 0 else shin_[msel], words, stats)
                        rs, rd = ratio_factors(ratio, light.num_samples)
                        sums[msel] = sums[msel] * torch.cat([rs, rs, rd, rd], dim=1)
                        stats.ratio_rows += n_mixed
                else:
                    sums = torch.empty(n_use, 4, dtype=torch.float32, device=dev)
                    for with_vis in (False, True):
                        part = mixed if with_vis else ~mixed
                        cnt = n_mixed if with_vis else n_use - n_mixed
                        if cnt == 0:
                            continue
                        psel = torch.nonzero(part).squeeze(1)
                        words = None
                        if with_vis:
                            words = light.pool[light.page_index[pg[psel].long()] * (P * P) + ip[psel].long()]
                        sums[psel] = self._light_sums(False, xl[psel], (sub_[psel],), light.samples,
                                                      shin_ if shin_.dim() == 0 else shin_[psel], words, cnt, stats)
                acc[li].index_add_(0, take(slots), with_keep_columns(sums, take(keep)) * take(wsum))
        return acc

    def _ratio_sums(self, xl: torch.Tensor, sub: torch.Tensor, samples: torch.Tensor, shin: torch.Tensor,
                    words: torch.Tensor, stats: RenderStats) -> torch.Tensor:
        """float32 [m, 5] :func:`pair_sums_ratio` over all samples of one light for m rows of mixed
        pages, in chunks of at most chunk_pairs (subsample, sample) pairs (eager kernel)."""
        m, n = int(xl.shape[0]), int(samples.shape[1])
        kern = self._analytic_kernels()
        # eager, a chunk's ~10 live [pairs] float32 temporaries: at most RATIO_EAGER_PAIRS pairs
        pairs = self.chunk_pairs if kern is not None else min(self.chunk_pairs, RATIO_EAGER_PAIRS)
        ks = min(n, self.sample_chunk, pairs)
        mc = max(1, pairs // ks)
        out = torch.zeros(m, 5, dtype=torch.float32, device=xl.device)
        for k0 in range(0, n, ks):
            k1 = min(n, k0 + ks)
            kk = torch.arange(k0, k1, device=xl.device, dtype=torch.int32)
            for m0 in range(0, m, mc):
                m1 = min(m, m0 + mc)
                sh = shin if shin.dim() == 0 else shin[m0:m1]
                args = [xl[m0:m1], sub[m0:m1], samples[:, k0:k1], sh, words[m0:m1], kk]
                if kern is None:
                    out[m0:m1] += pair_sums_ratio(*args)
                else:
                    out[m0:m1] += _padded_call(kern[2], args, rows=(0, 1, 3, 4), samples=(2, 5))
                stats.max_chunk_pairs = max(stats.max_chunk_pairs, (m1 - m0) * (k1 - k0))
        stats.pairs += m * n
        stats.vis_pairs += m * n
        return out


@dataclass
class _AnalyticState:
    polygons: list  # relight.render.analytic.LightPolygon per light
    radiance: list  # float64 [3] L_e per light (before the Look's multipliers)
    ltc: object  # relight.render.analytic.LtcTensors


@dataclass
class _CellData:
    """One surface's shading cells: ``rep`` int64 [n_cells] indices into the SurfaceData arrays,
    ``count`` float32 [n_cells, 1] covered subsamples per cell; with prefiltering ``nb`` float32
    [n_cells, 4, 2] and ``nb_ok`` bool [n_cells, 4] (relight.render.prefilter.uv_neighbours)."""

    rep: torch.Tensor
    count: torch.Tensor
    nb: torch.Tensor | None
    nb_ok: torch.Tensor | None


def _padded_call(fn, args: list, rows: tuple[int, ...], samples: tuple[int, ...]) -> torch.Tensor:
    """``fn(*args)`` of a compiled pair kernel with the row axis (dim 0 of ``args[rows]``) and the
    sample axis (the last dim of ``args[samples]``) padded to multiples of COMPILE_PAD (a compiled
    kernel specialises on sizes 0 and 1). Padding rows repeat row 0 and are dropped; padding samples
    repeat sample 0 with n_l.(y - c_l) = +inf (never contribute) and bit index 0."""
    a = list(args)
    m = int(a[rows[0]].shape[0])
    pm = -m % COMPILE_PAD
    if pm:
        for i in rows:
            t = a[i]
            if t.dim() > 0:
                a[i] = torch.cat([t, t[:1].expand(pm, *t.shape[1:])], dim=0)
    smp, bits = samples
    pk = -int(a[smp].shape[1]) % COMPILE_PAD
    if pk:
        pad = a[smp][:, :1].expand(-1, pk).clone()
        pad[4] = math.inf
        a[smp] = torch.cat([a[smp], pad], dim=1)
        a[bits] = torch.cat([a[bits], a[bits][:1].expand(pk)])
    if a[rows[-1]].shape[1] < 2:  # pool words: a size-1 axis would specialise the compiled kernel
        a[rows[-1]] = torch.cat([a[rows[-1]], torch.zeros_like(a[rows[-1]])], dim=1)
    for t in a:
        for dim in range(1, t.dim()):
            if t is not a[smp] and t is not a[rows[-1]]:
                torch._dynamo.mark_static(t, dim)
    torch._dynamo.mark_static(a[smp], 0)
    return fn(*a)[:m]


def _check_shading_rate(k, S: int, sg: int, su: int) -> int:
    """The shading rate k (None = S); InvalidRequest unless k is a whole number dividing S."""
    if k is None:
        return S
    divisors = [d for d in range(1, S + 1) if S % d == 0]
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or int(k) not in divisors:
        detail = (f"this bundle has S = max(ssGeometry {sg}, ssUV {su}) = {S} shading subsamples per pixel side, "
                  f"and the shading rate must be a whole number dividing S: one of {', '.join(map(str, divisors))}")
        raise InvalidRequest(f"shading_rate {k!r}: {detail}", detail)
    return int(k)


def _inv_positive(v: torch.Tensor) -> torch.Tensor:
    """1 / v where v > 0, else 0 (the ``inv_nwo`` column: f_spec = 0 where n.w_o <= 0, §10)."""
    pos = v > 0
    return torch.where(pos, 1.0 / torch.where(pos, v, torch.ones_like(v)), torch.zeros_like(v))
