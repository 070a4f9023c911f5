"""Visibility bits: packing, page classification and the streaming page builder.

Conventions (spec/bundle.md, visibility): sample k of a light is bit k % 32 of word k // 32, bit 1 =
visible. Pages are P x P geometry subsamples; classes are per light.
"""

from __future__ import annotations

import numpy as np

from .model import NO_PAGE, PAGE_LIT, PAGE_MIXED, PAGE_OCCLUDED, LightVisibility

__all__ = ["pack_bits", "unpack_bits", "PageBuilder", "build_light_visibility", "dense_visibility"]

_BIT_WEIGHTS = (np.uint32(1) << np.arange(32, dtype=np.uint32)).astype(np.uint32)


def pack_bits(bits: np.ndarray) -> np.ndarray:
    """Pack bool [..., N] into uint32 [..., ceil(N/32)], sample k -> word k//32, bit k%32."""
    bits = np.asarray(bits, dtype=bool)
    n = bits.shape[-1]
    words = (n + 31) // 32
    padded = np.zeros(bits.shape[:-1] + (words * 32,), dtype=bool)
    padded[..., :n] = bits
    grouped = padded.reshape(bits.shape[:-1] + (words, 32)).astype(np.uint32)
    return (grouped * _BIT_WEIGHTS).sum(axis=-1, dtype=np.uint64).astype(np.uint32)


def unpack_bits(words: np.ndarray, n: int) -> np.ndarray:
    """Unpack uint32 [..., K] into bool [..., n]; padding bits beyond n are ignored."""
    words = np.asarray(words, dtype=np.uint32)
    bits = (words[..., :, None] & _BIT_WEIGHTS) != 0
    return bits.reshape(words.shape[:-1] + (words.shape[-1] * 32,))[..., :n]


class PageBuilder:
    """Collects one light's visibility page by page, keeping only mixed pages as packed words.

    Converters call :meth:`add_page` once per page with that page's bits, so no more than one page of
    unpacked bits is ever held: memory is bounded by (mixed pages x P x P x words x 4 bytes).
    """

    def __init__(self, num_samples: int, pages_xy: tuple[int, int], page_size: int) -> None:
        if num_samples < 1:
            raise ValueError(f"a light needs at least 1 sample, got {num_samples}")
        self.num_samples = num_samples
        self.words = (num_samples + 31) // 32
        self.page_size = page_size
        px, py = pages_xy
        self.page_class = np.zeros((py, px), dtype=np.uint8)
        self.page_index = np.full((py, px), NO_PAGE, dtype=np.uint32)
        self._pool: list[np.ndarray] = []
        self._full = np.uint32(0xFFFFFFFF)
        rem = num_samples % 32
        self._last_mask = np.uint32(0xFFFFFFFF if rem == 0 else (1 << rem) - 1)

    def add_page(self, px: int, py: int, bits: np.ndarray, covered: np.ndarray) -> int:
        """Classify and store page (px, py).

        bits: bool [h, w, N] or packed uint32 [h, w, words], h, w <= P (edge pages may be smaller);
        covered: bool [h, w], subsamples that belong to a re-shadable surface. Returns the class.
        """
        bits = np.asarray(bits)
        words = bits if bits.dtype == np.uint32 else pack_bits(bits)
        if words.shape[-1] != self.words:
            raise ValueError(f"page ({px},{py}) has {words.shape[-1]} words, expected {self.words}")
        covered = np.asarray(covered, dtype=bool)
        words = words.copy()
        words[..., -1] &= self._last_mask
        cw = words[covered]
        if cw.size == 0 or not cw.any():
            cls = PAGE_OCCLUDED
        elif (cw[:, :-1] == self._full).all() and (cw[:, -1] == self._last_mask).all():
            cls = PAGE_LIT
        else:
            cls = PAGE_MIXED
        self.page_class[py, px] = cls
        if cls == PAGE_MIXED:
            p = self.page_size
            page = np.zeros((p, p, self.words), dtype=np.uint32)
            h, w = words.shape[:2]
            words[~covered] = 0
            page[:h, :w] = words
            self.page_index[py, px] = len(self._pool)
            self._pool.append(page)
        return cls

    def finish(self) -> LightVisibility:
        p = self.page_size
        pool = np.stack(self._pool) if self._pool else np.zeros((0, p, p, self.words), dtype=np.uint32)
        return LightVisibility(self.page_class, self.page_index, pool)


def build_light_visibility(bits: np.ndarray, covered: np.ndarray, page_size: int) -> LightVisibility:
    """Classify a whole dense visibility array of one light (small bundles, tests).

    bits: bool [Hs, Ws, N] (or packed uint32 [Hs, Ws, words] with ``num_samples`` implied by the
    bool form only); covered: bool [Hs, Ws].
    """
    bits = np.asarray(bits)
    if bits.dtype == np.uint32:
        raise ValueError("build_light_visibility needs unpacked bool bits [Hs, Ws, N]")
    hs, ws, n = bits.shape
    p = page_size
    pages = (-(-ws // p), -(-hs // p))
    b = PageBuilder(n, pages, p)
    for py in range(pages[1]):
        for px in range(pages[0]):
            sl = (slice(py * p, (py + 1) * p), slice(px * p, (px + 1) * p))
            b.add_page(px, py, bits[sl], covered[sl])
    return b.finish()


def dense_visibility(vis: LightVisibility, num_samples: int, shape: tuple[int, int], page_size: int) -> np.ndarray:
    """Expand one light's sparse visibility to bool [Hs, Ws, N] (the slow, obvious form for tests)."""
    hs, ws = shape
    p = page_size
    py_n, px_n = vis.page_class.shape
    out = np.zeros((py_n * p, px_n * p, num_samples), dtype=bool)
    for py in range(py_n):
        for px in range(px_n):
            c = int(vis.page_class[py, px])
            sl = (slice(py * p, (py + 1) * p), slice(px * p, (px + 1) * p))
            if c == PAGE_LIT:
                out[sl] = True
            elif c == PAGE_MIXED:
                out[sl] = unpack_bits(vis.pool[int(vis.page_index[py, px])], num_samples)
    return out[:hs, :ws]
