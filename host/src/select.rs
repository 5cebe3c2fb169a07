//! Exact order statistics of columns of f32 too large to hold: two passes over the values, in
//! memory independent of their number.
//!
//! Each value maps to a 32-bit key that sorts as [`f32::total_cmp`] does. The first pass counts
//! keys per column by their high 16 bits; the bucket holding each wanted rank is then known,
//! and the second pass counts the low 16 bits of the keys in those buckets only, which pins the
//! key at that rank, hence the value, bit for bit (signed zeros included). Memory: 512 KiB per
//! column and per wanted bucket.

/// Buckets per pass: 16 bits of the key.
const BUCKETS: usize = 1 << 16;

/// The key of `v`, ordered as `total_cmp` orders floats.
fn key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// The float of key `k`.
fn value(k: u32) -> f32 {
    f32::from_bits(if k & 0x8000_0000 != 0 {
        k & 0x7fff_ffff
    } else {
        !k
    })
}

fn high(k: u32) -> usize {
    (k >> 16) as usize
}

fn low(k: u32) -> usize {
    (k & 0xffff) as usize
}

/// The bucket of `counts` holding 0-based rank `rank`, and the rank within it.
fn locate(counts: &[u64], rank: u64) -> Option<(usize, u64)> {
    let mut below = 0u64;
    for (b, &c) in counts.iter().enumerate() {
        if rank < below + c {
            return Some((b, rank - below));
        }
        below += c;
    }
    None
}

/// The values at 0-based ranks `ranks` (in `total_cmp` order) of each of `columns` columns.
/// `pass` feeds every value as `(column, value)` and is called exactly twice, with the same
/// values each time. A rank at or past a column's count gives `None` for that entry.
pub fn select(
    columns: usize,
    ranks: &[u64],
    mut pass: impl FnMut(&mut dyn FnMut(usize, f32)),
) -> Vec<Vec<Option<f32>>> {
    let mut coarse = vec![vec![0u64; BUCKETS]; columns];
    pass(&mut |c, v| {
        if let Some(h) = coarse.get_mut(c).and_then(|h| h.get_mut(high(key(v)))) {
            *h += 1;
        }
    });
    // Per column, the wanted buckets (deduplicated) and each rank's bucket and rank inside it.
    let located: Vec<Vec<Option<(usize, u64)>>> = coarse
        .iter()
        .map(|counts| ranks.iter().map(|&r| locate(counts, r)).collect())
        .collect();
    drop(coarse);
    let mut wanted: Vec<Vec<(usize, Vec<u64>)>> = located
        .iter()
        .map(|col| {
            let mut buckets: Vec<usize> = col.iter().flatten().map(|&(b, _)| b).collect();
            buckets.sort_unstable();
            buckets.dedup();
            buckets
                .into_iter()
                .map(|b| (b, vec![0u64; BUCKETS]))
                .collect()
        })
        .collect();
    pass(&mut |c, v| {
        let k = key(v);
        if let Some(fine) = wanted
            .get_mut(c)
            .and_then(|w| w.iter_mut().find(|(b, _)| *b == high(k)))
            .and_then(|(_, counts)| counts.get_mut(low(k)))
        {
            *fine += 1;
        }
    });
    located
        .iter()
        .zip(&wanted)
        .map(|(col, buckets)| {
            col.iter()
                .map(|at| {
                    let (b, inside) = (*at)?;
                    let (_, counts) = buckets.iter().find(|(w, _)| *w == b)?;
                    let (l, _) = locate(counts, inside)?;
                    let k = u32::try_from(b << 16 | l).ok()?;
                    Some(value(k))
                })
                .collect()
        })
        .collect()
}
