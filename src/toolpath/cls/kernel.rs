//! Row kernels of the CL dilation: `out[x] = max_i row[x + base + i] − se[i]` for one cell row
//! and one row gap, folded into the output rows it feeds.
//!
//! - [`dilate_fold`]: register-blocked direct scan with branch-and-bound pruning. The row
//!   window is cut into segments of [`SEG`] terms; a block of `B` outputs scans a segment only
//!   if, in some output lane, the segment's flat max (one load per lane from a per-row sliding
//!   max) less its smallest penalty beats the lowest value that lane's output rows already
//!   hold. Rows are fed in increasing row gap, so the near rows (cheap penalties) set the floor
//!   that prunes the far, steep ones. On the benchmark surface (1024², 6 mm ball at 0.1 mm, up
//!   to 52° slopes) 23 % of the segments of rows at gap ≥ 1 are scanned.
//! - [`dilate_row`]: the monotone deque for wide windows (convex `se`), O(log w) per sample.
//!
//! Generic over the lane type ([`Lane`]: f64, or f32 for twice the SIMD lanes on the
//! baseline x86-64 target); max and compare are exact in either, so results depend neither on
//! the order of folding nor on the thread count.

use std::ops::Sub;

/// A height type the kernels run on.
pub(crate) trait Lane:
    Copy + PartialOrd + Sub<Output = Self> + Send + Sync + 'static
{
    const NEG_INF: Self;
}

impl Lane for f64 {
    const NEG_INF: f64 = f64::NEG_INFINITY;
}

impl Lane for f32 {
    const NEG_INF: f32 = f32::NEG_INFINITY;
}

/// Terms of the structuring function per pruning segment.
pub(crate) const SEG: usize = 8;

/// A plain select (not `f64::max`, whose NaN rule blocks vectorisation).
#[inline(always)]
fn mx<T: Lane>(a: T, b: T) -> T {
    if b > a {
        b
    } else {
        a
    }
}

#[inline(always)]
fn mn<T: Lane>(a: T, b: T) -> T {
    if b < a {
        b
    } else {
        a
    }
}

/// The 1-D structuring function of one row gap: `se[i]` is the penalty at cell offset
/// `o_lo + i`; `segs` are `[i0, i1)` ranges of [`SEG`] terms with the smallest penalty in each.
#[derive(Debug, Clone)]
pub(crate) struct RowSe<T> {
    pub se: Vec<T>,
    pub o_lo: isize,
    segs: Vec<(usize, usize, T)>,
}

impl<T: Lane> RowSe<T> {
    pub fn new(se: Vec<T>, o_lo: isize) -> RowSe<T> {
        let segs = (0..se.len())
            .step_by(SEG)
            .map(|i0| {
                let i1 = (i0 + SEG).min(se.len());
                let m = se[i0..i1].iter().copied().fold(se[i0], mn);
                (i0, i1, m)
            })
            .collect();
        RowSe { se, o_lo, segs }
    }
}

/// `acc[l] = max(acc[l], max_i win[i + l] − se[i])`: `B` accumulators stay in registers across
/// the window, so the loop is loads, subtracts and maxes.
#[inline(always)]
fn scan_block<T: Lane, const B: usize>(win: &[T], se: &[T], acc: &mut [T; B]) {
    for (i, &e) in se.iter().enumerate() {
        let src: &[T; B] = win[i..i + B].try_into().expect("slice of length B");
        for l in 0..B {
            acc[l] = mx(acc[l], src[l] - e);
        }
    }
}

/// Folds `src` into `out` by max.
#[inline]
pub(crate) fn fold<T: Lane>(out: &mut [T], src: &[T]) {
    for (o, &s) in out.iter_mut().zip(src) {
        *o = mx(*o, s);
    }
}

/// `out[q] = max(row[q .. q + SEG])` (clipped at the row's end): the flat dilation that bounds
/// a whole segment per output lane. Three doubling passes, each vectorised.
pub(crate) fn segment_max<T: Lane>(row: &[T], out: &mut Vec<T>) {
    out.clear();
    out.extend_from_slice(row);
    let n = row.len();
    let mut span = 1;
    while span < SEG {
        for q in 0..n.saturating_sub(span) {
            out[q] = mx(out[q], out[q + span]);
        }
        span *= 2;
    }
}

/// Per-band scratch of [`dilate_fold`].
pub(crate) struct Scratch<T> {
    smax: Vec<T>,
}

impl<T> Default for Scratch<T> {
    fn default() -> Self {
        Scratch { smax: Vec::new() }
    }
}

/// Dilates `row` by `rs` (output `x` takes `row[x + base + i] − se[i]`) and folds the result
/// into each output row of `band` starting at the offsets `outs` (`n` outputs each).
///
/// With `prune`, a block of `B` outputs bounds each window segment lane by lane by the
/// segment's flat max less its smallest penalty, against the lowest value the block's output
/// rows hold in that lane (raised by what this row has already given): a segment that cannot
/// raise any lane is skipped. The bound is ≥ every term it stands for (rounding is monotone),
/// so pruning never changes a value. (Scanning the most promising segment first was tried: the
/// reordering cost more than it saved.)
#[allow(clippy::too_many_arguments)]
pub(crate) fn dilate_fold<T: Lane, const B: usize>(
    row: &[T],
    rs: &RowSe<T>,
    base: usize,
    band: &mut [T],
    outs: &[usize],
    n: usize,
    prune: bool,
    scratch: &mut Scratch<T>,
) {
    let se = &rs.se;
    let w = se.len();
    if prune {
        segment_max(row, &mut scratch.smax);
    }
    let mut x = 0;
    while x + B <= n {
        let mut acc = [T::NEG_INF; B];
        if prune {
            let mut floor = [T::NEG_INF; B];
            for (k, &off) in outs.iter().enumerate() {
                let cur: &[T; B] = band[off + x..off + x + B].try_into().expect("B");
                for l in 0..B {
                    floor[l] = if k == 0 { cur[l] } else { mn(floor[l], cur[l]) };
                }
            }
            let smax = &scratch.smax;
            let bound = |i0: usize| -> &[T; B] {
                smax[base + x + i0..base + x + i0 + B]
                    .try_into()
                    .expect("B")
            };
            for &(i0, i1, emin) in &rs.segs {
                let ub = bound(i0);
                let mut wins = false;
                for l in 0..B {
                    wins |= ub[l] - emin > mx(floor[l], acc[l]);
                }
                if wins {
                    scan_block(
                        &row[base + x + i0..base + x + i1 + B - 1],
                        &se[i0..i1],
                        &mut acc,
                    );
                }
            }
        } else {
            for &(i0, i1, _) in &rs.segs {
                scan_block(
                    &row[base + x + i0..base + x + i1 + B - 1],
                    &se[i0..i1],
                    &mut acc,
                );
            }
        }
        for &off in outs {
            fold(&mut band[off + x..off + x + B], &acc);
        }
        x += B;
    }
    for xx in x..n {
        let win = &row[base + xx..base + xx + w];
        let m = win
            .iter()
            .zip(se)
            .fold(T::NEG_INF, |m, (&r, &e)| mx(m, r - e));
        for &off in outs {
            band[off + xx] = mx(band[off + xx], m);
        }
    }
}

/// `out[x] = max_i row[x + base + i] − se[i]` for a convex `se`, via a monotone deque.
pub(crate) fn dilate_row<T: Lane>(row: &[T], se: &[T], base: isize, out: &mut [T]) {
    let n = out.len() as isize;
    let w = se.len() as isize;
    // Candidate q is valid for x in [q − base − w + 1, q − base].
    let val = |q: isize, x: isize| row[q as usize] - se[(q - x - base) as usize];
    let last_x = |q: isize| q - base;
    // A deque as a vector with a head index: candidates in increasing q, each with the first
    // x from which it beats every older candidate still held.
    let cap = (n + w) as usize;
    let mut qs: Vec<isize> = Vec::with_capacity(cap);
    let mut starts: Vec<isize> = Vec::with_capacity(cap);
    let mut head = 0usize;
    let mut next_q = base;
    for x in 0..n {
        // Expiry is monotone in q, so expired candidates are all at the front.
        while head < qs.len() && last_x(qs[head]) < x {
            head += 1;
        }
        while next_q < x + base + w {
            let q = next_q;
            next_q += 1;
            let start = loop {
                if qs.len() == head {
                    break x;
                }
                let (b, bs) = (qs[qs.len() - 1], starts[qs.len() - 1]);
                let s = bs.max(x);
                if val(q, s) >= val(b, s) {
                    qs.pop();
                    starts.pop();
                    continue;
                }
                // First x in (s, last_x(b)] where q wins, else just after b expires. The
                // crossing tends to lie early, so gallop from the start.
                let (mut lo, mut hi) = (s, last_x(b) + 1);
                let mut step = 1;
                while hi - lo > 1 {
                    let probe = (lo + step).min(hi - 1);
                    if val(q, probe) >= val(b, probe) {
                        hi = probe;
                        break;
                    }
                    lo = probe;
                    step *= 2;
                }
                while hi - lo > 1 {
                    let mid = lo + (hi - lo) / 2;
                    if val(q, mid) >= val(b, mid) {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                break hi;
            };
            qs.push(q);
            starts.push(start);
        }
        while head + 1 < qs.len() && starts[head + 1] <= x {
            head += 1;
        }
        out[x as usize] = val(qs[head], x);
    }
}
