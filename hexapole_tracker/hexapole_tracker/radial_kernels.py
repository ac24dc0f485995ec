"""Compiled per-pixel loops of the tracker (numba): the radial profile by linear splat, one symmetric
Gauss-Newton step, and the nearest-bin radius vector with its sigma clipping and the angular sampling of its
inner bins; before them the frame's photoelectrons with its 4 x 4 blocks, the blocks' background, and the loops
around the coarse centre's FFT (its tapered input and its peak).

Why compiled (docs/tracking.md "Latency"): each of these walks the pixels of the ROI once or twice,
doing a dozen arithmetic operations per pixel. As numpy expressions every operation is a pass over
the whole ROI with a temporary array (about 20 passes per lateral step), and at 64-128 px the call
overhead and memory traffic of those passes, not the arithmetic, set the time. One loop per pass,
in float64, with no temporaries, does the same arithmetic 3-6x faster.

The formulas are those of radial_profile.py and centroid.py (where they are documented); these
functions only evaluate them. Radii of the linear splat are clamped to [1e-6 px, (n_bins - 2) h]
(1 / r finite for a pixel on the centre; every pixel has a next bin). Compiled on first use and
cached on disk (numba's cache=True, beside the module), so a process after the first starts in
milliseconds. error_model="numpy" throughout: a division by zero gives inf or NaN, which the callers
test, instead of an exception in the middle of a frame. Loops are split so that the compiler can
vectorise them: the arithmetic of a row apart from its gathers and scatters; only the step's sums
(SUMS_FASTMATH) are reordered, everything else keeps numpy's or the plain loop's order and floats.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

CACHE = True
SUMS_FASTMATH = {"reassoc", "contract", "arcp"}
"""LLVM's fast-math flags of the loops whose sums may be reordered (vectorised): not "nnan" or "ninf", so that the
NaN test of a masked pixel stays."""


@njit(cache=CACHE, nogil=True, error_model="numpy")
def _splat(image, r0, r1, c0, c1, centre_r, centre_c, h, n_bins, scaled):
    """(values, counts) of the linear splat (splat_profile); scaled[row - r0, col - c0] receives r / h of each pixel (clamped)."""
    sums = np.zeros(n_bins)
    counts = np.zeros(n_bins)
    lo, hi = 1e-6 / h, n_bins - 2.0
    inv_h = 1.0 / h
    for row in range(r0, r1):
        dy = (row - centre_r) * inv_h
        dy2 = dy * dy
        line = scaled[row - r0]
        for col in range(c0, c1):
            dx = (col - centre_c) * inv_h
            line[col - c0] = math.sqrt(dy2 + dx * dx)
        for col in range(c0, c1):
            s = min(max(line[col - c0], lo), hi)
            line[col - c0] = s
            v = float(image[row, col])
            if v != v:  # a masked pixel (NaN) counts for nothing
                continue
            i = int(s)
            f = s - i
            fv = f * v
            sums[i] += v - fv
            sums[i + 1] += fv
            counts[i] += 1.0 - f
            counts[i + 1] += f
    values = np.zeros(n_bins)
    for b in range(n_bins):
        if counts[b] > 1e-9:
            values[b] = sums[b] / counts[b]
    return values, counts


@njit(cache=CACHE, nogil=True, error_model="numpy")
def splat_profile(image, r0, r1, c0, c1, centre_r, centre_c, h, n_bins):
    """(values, counts) per bin of the pixels image[r0:r1, c0:c1] about (centre_r, centre_c) px: linear splat.

    A pixel at r = (i + f) h gives (1 - f) of itself to bin i and f to bin i + 1; a value is the
    weighted mean of its bin (0 where the counts are at most 1e-9)."""
    return _splat(image, r0, r1, c0, c1, centre_r, centre_c, h, n_bins, np.empty((r1 - r0, c1 - c0)))


@njit(cache=CACHE, nogil=True, error_model="numpy")
def symmetric_step(image, r0, r1, c0, c1, centre_r, centre_c, h, n_bins, extra_variance_e2, robust_k):
    """One Gauss-Newton step of the symmetric refinement over the pixels image[r0:r1, c0:c1] (centroid.refine_symmetric).

    The model is the block's own radial profile about the centre (splat_profile), interpolated back
    onto each pixel with its slope; weights 1 / (max(model, 0) + extra_variance_e2), Huber-limited at
    robust_k noise stds when robust_k > 0. Returns (a11, a12, a22, b1, b2, misfit, pixels): the
    normal equations of the centre (row, col) (A (d_row, d_col) = -b) and the sum of weighted
    squared residuals, and the number of pixels used (a NaN pixel is masked: left out of everything)."""
    scaled = np.empty((r1 - r0, c1 - c0))
    values, _ = _splat(image, r0, r1, c0, c1, centre_r, centre_c, h, n_bins, scaled)
    return _normal_equations(image, r0, r1, c0, c1, centre_r, centre_c, h, values, scaled, extra_variance_e2, robust_k)


@njit(cache=CACHE, nogil=True, error_model="numpy", fastmath=SUMS_FASTMATH)
def _normal_equations(image, r0, r1, c0, c1, centre_r, centre_c, h, values, scaled, extra_variance_e2, robust_k):
    """symmetric_step's sums over the pixels, given the profile (values) and each pixel's radius in bins (scaled).

    Per row, a first loop gathers the profile's value and slope at each pixel's radius; the second then only does
    arithmetic, branch-free, so that with SUMS_FASTMATH the compiler vectorises it and its sums (the order of the
    additions within a row is the compiler's: the sums agree with the plain loop's to about 1e-15 of their size)."""
    k = robust_k if robust_k > 0.0 else np.inf
    q_factor = 1.0 / (h * h)  # slope / r = (step / h) / (s h)
    a11 = a12 = a22 = b1 = b2 = misfit = 0.0
    masked = 0
    n_cols = c1 - c0
    model = np.empty(n_cols)
    q = np.empty(n_cols)
    for row in range(r0, r1):
        dy = row - centre_r
        line = scaled[row - r0]
        for col in range(n_cols):
            s = line[col]
            i = int(s)
            step = values[i + 1] - values[i]
            model[col] = values[i] + (s - i) * step
            q[col] = step * q_factor / s
        pixels = image[row]
        s_ww = s_wx = s_wxx = s_r = s_rx = 0.0  # this row's sums of w q^2 (1, dx, dx^2) and w q residual (1, dx)
        for col in range(n_cols):
            dx = col + c0 - centre_c
            v = np.float64(pixels[col + c0])
            valid = v == v  # a NaN pixel is masked: weight 0
            masked += 0 if valid else 1
            weight = 1.0 / (max(model[col], 0.0) + extra_variance_e2)
            residual = v - model[col] if valid else 0.0
            z = abs(residual) * math.sqrt(weight)  # the residual in noise stds: Huber beyond k
            weight = (weight if valid else 0.0) * (k / z if z > k else 1.0)
            wq = weight * q[col]
            wqq = wq * q[col]
            s_ww += wqq
            s_wx += wqq * dx
            s_wxx += wqq * dx * dx
            s_r += wq * residual
            s_rx += wq * residual * dx
            misfit += weight * residual * residual
        a11 += s_ww * dy * dy
        a12 += s_wx * dy
        a22 += s_wxx
        b1 += s_r * dy
        b2 += s_rx
    return a11, a12, a22, b1, b2, misfit, (r1 - r0) * n_cols - masked


@njit(cache=CACHE, nogil=True, error_model="numpy")
def _disc_row(centre_c, reach, dy, cols):
    """(first, end) columns of the row dy px from the centre that hold every pixel within reach px of it, clipped to the
    cols of the image (a column of margin each side; empty, first >= end, when the row is beyond reach)."""
    half = reach * reach - dy * dy
    if half < 0.0:
        return 0, 0
    half = math.sqrt(half)
    return max(int(centre_c - half), 0), min(int(centre_c + half) + 2, cols)


@njit(cache=CACHE, nogil=True, error_model="numpy")
def _angular_sums(image, index, centre_r, centre_c, h, orders, radial_terms, n_inner, values, limit, angular, ff, vf, moments):
    """Adds the pixels of the first n_inner bins (those within limit of their bin's value: every pixel when limit[i] is
    inf) to the angular sums of their bins: cos n t and sin n t for every n of orders (ascending), t = atan2(dy, dx) the
    pixel's direction from the centre (and the moments when asked). The powers of (dx + i dy) / r give them, of
    (dx + i dy)^2 / r^2 (no square root) when every order is even; a pixel on the centre adds 0. Then radial_terms
    (0, 1 or 2) features of the pixel's radial offset from its bin's centre, u = 2 (r / h - i) in [-1, 1]: u and
    (3 u^2 - 1) / 2 (Legendre P1, P2: 0 on average over a uniform spread of radii within the bin). Only the disc of
    pixels about the centre that holds those bins is visited: a loop of its own, so that the pass over the whole image
    stays a plain one."""
    rows, cols = image.shape
    reach = (n_inner + 0.5) * h
    r0, r1 = max(int(centre_r - reach), 0), min(int(centre_r + reach) + 2, rows)
    n_angular = 2 * orders.size
    n_features = n_angular + radial_terms
    feature = np.zeros(n_features)
    even = True
    for j in range(orders.size):
        if orders[j] % 2:
            even = False
    step = 2 if even else 1
    for row in range(r0, r1):
        dy = row - centre_r
        c0, c1 = _disc_row(centre_c, reach, dy, cols)
        for col in range(c0, c1):
            i = index[row, col]
            if i >= n_inner:
                continue
            v = float(image[row, col])
            if not abs(v - values[i]) <= limit[i]:
                continue
            dx = col - centre_c
            r2 = dx * dx + dy * dy
            if r2 <= 0.0:
                continue
            if even:
                inv = 1.0 / r2
                c, s = (dx * dx - dy * dy) * inv, 2.0 * dx * dy * inv
            else:
                inv = 1.0 / math.sqrt(r2)
                c, s = dx * inv, dy * inv
            pc, ps = 1.0, 0.0
            n = 0
            for j in range(orders.size):
                while n < orders[j]:
                    pc, ps = pc * c - ps * s, pc * s + ps * c
                    n += step
                angular[2 * j, i] += pc
                angular[2 * j + 1, i] += ps
                feature[2 * j] = pc
                feature[2 * j + 1] = ps
            if radial_terms:
                u = 2.0 * (math.sqrt(r2) / h - i)
                angular[n_angular, i] += u
                feature[n_angular] = u
                if radial_terms > 1:
                    p2 = 1.5 * u * u - 0.5
                    angular[n_angular + 1, i] += p2
                    feature[n_angular + 1] = p2
            if moments:
                for j in range(n_features):
                    vf[i, j] += v * feature[j]
                    for k in range(n_features):
                        ff[i, j, k] += feature[j] * feature[k]


@njit(cache=CACHE, nogil=True, error_model="numpy")
def _means(angular, counts):
    """The angular sums divided in place by their bins' pixel counts (0 where a bin is empty)."""
    for b in range(angular.shape[1]):
        for j in range(angular.shape[0]):
            angular[j, b] = angular[j, b] / counts[b] if counts[b] > 0 else 0.0
    return angular


@njit(cache=CACHE, nogil=True, error_model="numpy")
def radius_vector(image, centre_r, centre_c, h, n_bins, clip_sigma, extra_variance_e2, orders, radial_terms, n_inner, moments):
    """(values, counts, angular, ff, vf) over the whole image about (centre_r, centre_c) px, each pixel in the bin round(r / h).

    NaN pixels are masked: in no bin. clip_sigma > 0: one pass of sigma clipping, pixels beyond clip_sigma * sqrt(max(value, 0) +
    extra_variance_e2) of their bin's mean left out and the bins recomputed (RadialProfiler.radius_vector).
    angular (2 len(orders) + radial_terms, n_inner): the means over each of the first n_inner bins' pixels (those kept) of
    cos n t, sin n t for every n of orders (t: the pixel's direction from the centre; 0 in an empty bin), then of the
    radial_terms features of the pixels' radial offsets from their bin's centre (_angular_sums).
    moments: also ff (n_inner, J, J), the sums of the products of those features, and vf (n_inner, J), the
    sums of the pixel values times them (the calibration's regression); else both empty."""
    rows, cols = image.shape
    index = np.empty((rows, cols), dtype=np.int32)
    sums = np.zeros(n_bins)
    counts = np.zeros(n_bins)
    lowest = np.full(n_bins, np.inf)  # per bin: the extreme pixel values, so that a frame with nothing to clip needs no second pass
    highest = np.full(n_bins, -np.inf)
    n_features = 2 * orders.size + radial_terms
    angular = np.zeros((n_features, n_inner))
    m = n_inner if moments else 0
    ff = np.zeros((m, n_features, n_features))
    vf = np.zeros((m, n_features))
    inv_h = 1.0 / h
    top = n_bins - 1
    for row in range(rows):
        dy = (row - centre_r) * inv_h
        dy2 = dy * dy
        line = index[row]
        for col in range(cols):  # the bins of a row first: a loop of its own, which the compiler vectorises
            dx = (col - centre_c) * inv_h
            line[col] = min(int(math.sqrt(dy2 + dx * dx) + 0.5), top)
        for col in range(cols):
            v = float(image[row, col])
            if v != v:  # a masked pixel (NaN): in no bin, and left out by the clipping pass's comparison too
                continue
            i = line[col]
            sums[i] += v
            counts[i] += 1.0
            lowest[i] = min(lowest[i], v)
            highest[i] = max(highest[i], v)
    values = np.zeros(n_bins)
    for b in range(n_bins):
        if counts[b] > 0:
            values[b] = sums[b] / counts[b]
    limit = np.full(n_bins, np.inf)
    if n_inner > 0:
        _angular_sums(image, index, centre_r, centre_c, h, orders, radial_terms, n_inner, values, limit, angular, ff, vf, moments)
    if not clip_sigma > 0:
        return values, counts, _means(angular, counts), ff, vf
    for b in range(n_bins):
        limit[b] = clip_sigma * math.sqrt(max(values[b], 0.0) + extra_variance_e2)
    flagged = np.zeros(n_bins, dtype=np.bool_)  # the bins with a pixel beyond the limit
    last = -1
    for b in range(n_bins):
        if counts[b] > 0 and (highest[b] - values[b] > limit[b] or values[b] - lowest[b] > limit[b]):
            flagged[b] = True
            last = b
    if last < 0:
        return values, counts, _means(angular, counts), ff, vf
    # The other bins keep their sums; a flagged bin's are summed again over its kept pixels, in the same order. A
    # pixel of bin i <= last (round(r / h)) is within (last + 0.5) h of the centre, so only that disc is visited (the
    # whole image when the last bin, which holds every radius beyond it, is flagged).
    kept_sums = sums.copy()
    kept_counts = counts.copy()
    for b in range(n_bins):
        if flagged[b]:
            kept_sums[b] = 0.0
            kept_counts[b] = 0.0
    reach = (last + 1.0) * h if last < top else rows + cols + 1.0
    for row in range(max(int(centre_r - reach), 0), min(int(centre_r + reach) + 2, rows)):
        c0, c1 = _disc_row(centre_c, reach, row - centre_r, cols)
        for col in range(c0, c1):
            i = index[row, col]
            if flagged[i]:
                v = float(image[row, col])
                if abs(v - values[i]) <= limit[i]:
                    kept_sums[i] += v
                    kept_counts[i] += 1.0
    if n_inner > 0:  # the same for the angular sums: a flagged inner bin's again over its kept pixels, the others' kept
        inner_limit = np.full(n_bins, -1.0)  # (no pixel is within -1 of its bin's value)
        for b in range(n_inner):
            if flagged[b]:
                inner_limit[b] = limit[b]
                angular[:, b] = 0.0
                if moments:
                    ff[b] = 0.0
                    vf[b] = 0.0
        _angular_sums(image, index, centre_r, centre_c, h, orders, radial_terms, n_inner, values, inner_limit, angular, ff, vf, moments)
    kept = np.zeros(n_bins)
    for b in range(n_bins):
        if kept_counts[b] > 0:
            kept[b] = kept_sums[b] / kept_counts[b]
    return kept, kept_counts, _means(angular, kept_counts), ff, vf


@njit(cache=CACHE, nogil=True, error_model="numpy")
def _symmetric_value(values, counts, s, top):
    """The radius vector (values, counts) at s bins from the centre, linearly between its bin centres (an empty bin
    takes its neighbour's value; s clamped to the last pair of bins)."""
    s = min(s, top)
    i = int(s)
    f = s - i
    low = values[i] if counts[i] > 0 else values[i + 1]
    high = values[i + 1] if counts[i + 1] > 0 else low
    return low + f * (high - low)


@njit(cache=CACHE, nogil=True, error_model="numpy")
def symmetric_image(rows, cols, centre_r, centre_c, h, values, counts):
    """(rows, cols) float64 image of one radially symmetric bead: the radius vector (values, counts) about
    (centre_r, centre_c) px interpolated linearly between its bin centres (an empty bin takes its neighbour's value;
    beyond the last pair of bins, their line at its end)."""
    out = np.empty((rows, cols))
    top = values.size - 2
    inv_h = 1.0 / h
    for row in range(rows):
        dy = (row - centre_r) * inv_h
        for col in range(cols):
            dx = (col - centre_c) * inv_h
            s = min(math.sqrt(dy * dy + dx * dx), top)
            i = int(s)
            f = s - i
            low = values[i] if counts[i] > 0 else values[i + 1]
            high = values[i + 1] if counts[i + 1] > 0 else low
            out[row, col] = low + f * (high - low)
    return out


@njit(cache=CACHE, nogil=True, error_model="numpy")
def normalised_residual(image, centre_r, centre_c, h, values, counts, extra_variance_e2):
    """(image - model) / sqrt(max(model, 0) + extra_variance_e2) per pixel (float32), the model the radius vector
    (values, counts) about (centre_r, centre_c) px (symmetric_image): the image's departure from one radially
    symmetric bead in shot-noise stds."""
    rows, cols = image.shape
    model = symmetric_image(rows, cols, centre_r, centre_c, h, values, counts)
    out = np.empty((rows, cols), dtype=np.float32)
    for row in range(rows):
        for col in range(cols):
            m = model[row, col]
            out[row, col] = (float(image[row, col]) - m) / math.sqrt(max(m, 0.0) + extra_variance_e2)
    return out


@njit(cache=CACHE, nogil=True, error_model="numpy")
def photoelectrons(frame, gain_e_per_adu, offset_e, saturated_adu, inverse_flat):
    """(image, binned, saturated) of a raw frame in one pass: image = (frame * gain - offset_e) * inverse_flat
    (float32, photoelectrons divided by the flat field, flat_field.py; an array of ones without one), binned the
    means of its 4 x 4 pixel blocks (a remainder of rows or columns left out), saturated the number of pixels at or above
    saturated_adu. Each row in loops of their own (the conversion, the count, the blocks' sums in order), so that the
    compiler vectorises the first two."""
    rows, cols = frame.shape
    image = np.empty((rows, cols), dtype=np.float32)
    binned = np.zeros((rows // 4, cols // 4), dtype=np.float32)
    gain, offset = np.float32(gain_e_per_adu), np.float32(offset_e)
    saturated = 0
    blocks = cols // 4
    for row in range(rows):
        raw, line, flat = frame[row], image[row], inverse_flat[row]
        for col in range(cols):
            line[col] = (np.float32(raw[col]) * gain - offset) * flat[col]
        for col in range(cols):
            saturated += 1 if raw[col] >= saturated_adu else 0
        if row < rows // 4 * 4:
            block_row = binned[row // 4]
            for b in range(blocks):
                total = block_row[b]
                for j in range(4 * b, 4 * b + 4):
                    total += line[j]
                block_row[b] = total
    for r in range(rows // 4):
        for c in range(blocks):
            binned[r, c] *= np.float32(1.0 / 16)
    return image, binned, saturated


@njit(cache=CACHE, nogil=True, error_model="numpy")
def background_and_bead_bins(binned, sigmas_per_std, extra_variance_e2):
    """(background, bead bins) of a 4 x 4-binned frame (Tracker.lateral): the median of the blocks (the mean of the two
    middle ones for an even count), and the number of blocks that differ from it by more than sigmas_per_std times a
    pixel's noise std, sqrt(background + extra_variance_e2)."""
    values = np.empty(binned.size)
    n = 0
    for r in range(binned.shape[0]):
        for c in range(binned.shape[1]):
            values[n] = binned[r, c]
            n += 1
    background = np.median(values)
    threshold = sigmas_per_std * math.sqrt(background + extra_variance_e2)
    significant = 0
    for b in range(n):
        if abs(values[b] - background) > threshold:
            significant += 1
    return background, significant


@njit(cache=CACHE, nogil=True, error_model="numpy")
def tapered_padded(binned, background):
    """(binned - background) (1 - (d / R)^2)+ in the first quadrant of a float32 array of twice the size, zeros
    elsewhere (centroid.coarse_centre: d the distance from the block image's centre, R its half width along each
    axis); the taper in float64 rounded to float32, the rest in float32."""
    rows, cols = binned.shape
    padded = np.zeros((2 * rows, 2 * cols), dtype=np.float32)
    level = np.float32(background)
    for r in range(rows):
        dr = (r - (rows - 1) / 2) / (rows / 2)
        for c in range(cols):
            dc = (c - (cols - 1) / 2) / (cols / 2)
            taper = np.float32(max(1.0 - dr * dr - dc * dc, 0.0))
            padded[r, c] = (np.float32(binned[r, c]) - level) * taper
    return padded


@njit(cache=CACHE, nogil=True, error_model="numpy")
def _vertex(left, middle, right):
    """The offset of the vertex of the parabola through three equally spaced float32 values from the middle one (0
    unless it is a maximum), in float32."""
    curvature = left - np.float32(2.0) * middle + right
    return np.float32(0.5) * (left - right) / curvature if curvature < 0 else np.float32(0.0)


@njit(cache=CACHE, nogil=True, error_model="numpy")
def autoconvolution_peak(auto, rows, cols, block_px):
    """(found, row, col) of centroid.coarse_centre from the autoconvolution auto (float32; its first rows x cols values
    are the linear autoconvolution): the first largest value, refined by the vertex of the parabola through its
    neighbours along each axis, halved and scaled from blocks to pixels; found False when that value is not positive
    (or not a number). In float32, as the numpy scalars it replaces."""
    best_r, best_c = 0, 0
    best = auto[0, 0]
    for r in range(rows):
        for c in range(cols):
            v = auto[r, c]
            if v != v:
                return False, np.nan, np.nan
            if v > best:
                best, best_r, best_c = v, r, c
    if not best > 0:
        return False, np.nan, np.nan
    s_r = np.float32(best_r)
    if 0 < best_r < rows - 1:
        s_r = s_r + _vertex(auto[best_r - 1, best_c], best, auto[best_r + 1, best_c])
    s_c = np.float32(best_c)
    if 0 < best_c < cols - 1:
        s_c = s_c + _vertex(auto[best_r, best_c - 1], best, auto[best_r, best_c + 1])
    offset = np.float32((block_px - 1) / 2)  # binned index j covers pixels block j .. block j + block - 1
    block = np.float32(block_px)
    return True, float(block * s_r / np.float32(2.0) + offset), float(block * s_c / np.float32(2.0) + offset)
