//! The bf16 products against their definition: both operands rounded to bf16, the products
//! summed in f64. The fast tile and the portable one reach it to f32 summation error, at edge
//! shapes (odd depths, partial tiles) and at the published head's block shapes.

use actionmap_trainer::bf16::kernel::Kernel;
use actionmap_trainer::bf16::pack::bf16;
use actionmap_trainer::bf16::{self as b16, WeightGrad};

fn r(x: f32) -> f64 {
    f64::from(f32::from_bits(u32::from(bf16(x)) << 16))
}

fn data(n: usize, seed: u32) -> Vec<f32> {
    (0..n)
        .map(|j| ((j as f32 + seed as f32 * 0.61) * 0.7311).sin() * (1.0 + (j % 5) as f32))
        .collect()
}

/// `c[m][n] = sum_k a(m, k) b(k, n)` of the rounded values, and the sum of |terms|.
fn reference(
    m: usize,
    n: usize,
    k: usize,
    a: impl Fn(usize, usize) -> f32,
    b: impl Fn(usize, usize) -> f32,
) -> (Vec<f64>, Vec<f64>) {
    let (mut c, mut mag) = (vec![0.0; m * n], vec![0.0; m * n]);
    for i in 0..m {
        for j in 0..n {
            for d in 0..k {
                let t = r(a(i, d)) * r(b(d, j));
                c[i * n + j] += t;
                mag[i * n + j] += t.abs();
            }
        }
    }
    (c, mag)
}

/// Within f32's bound for a sum of `depth` terms (plus one addend): a term left out or
/// paired with the wrong partner is ~`mag / depth` off, far outside it.
fn close(got: &[f32], want: &[f64], mag: &[f64], depth: usize, what: &str) {
    assert_eq!(got.len(), want.len());
    for (idx, ((&g, &w), &s)) in got.iter().zip(want).zip(mag).enumerate() {
        let tol = (depth + 2) as f64 * f64::from(f32::EPSILON) * (s + w.abs()) + 1e-30;
        assert!(
            (f64::from(g) - w).abs() <= tol,
            "{what}: element {idx}: {g} against {w} (tolerance {tol})"
        );
    }
}

const SHAPES: [(usize, usize, usize); 4] = [(1, 1, 1), (5, 7, 3), (33, 1025, 70), (64, 300, 517)];

#[test]
fn linear_is_the_rounded_product_added_to_y() {
    for kern in Kernel::available() {
        for (rows, i, o) in SHAPES {
            let (x, w) = (data(rows * i, 1), data(o * i, 2));
            let (start, bias) = (data(rows * o, 3), data(o, 12));
            let mut y = start.clone();
            b16::linear(kern, &x, rows, i, &w, o, None, &mut y);
            let (want, mag) = reference(rows, o, i, |a, d| x[a * i + d], |d, b| w[b * i + d]);
            let added: Vec<f64> = want
                .iter()
                .zip(&start)
                .map(|(v, &s)| v + f64::from(s))
                .collect();
            close(
                &y,
                &added,
                &mag,
                i,
                &format!("{kern:?} linear {rows}x{i}x{o}"),
            );
            // With the bias: whatever `y` held is replaced.
            b16::linear(kern, &x, rows, i, &w, o, Some(&bias), &mut y);
            let biased: Vec<f64> = want
                .iter()
                .enumerate()
                .map(|(j, v)| v + f64::from(bias[j % o]))
                .collect();
            close(
                &y,
                &biased,
                &mag,
                i,
                &format!("{kern:?} linear with bias {rows}x{i}x{o}"),
            );
        }
    }
}

#[test]
fn input_grad_is_the_rounded_product_set_or_added() {
    for kern in Kernel::available() {
        for (rows, i, o) in SHAPES.into_iter().chain([(24, 40, 1100)]) {
            let (dy, w) = (data(rows * o, 4), data(o * i, 5));
            let (want, mag) = reference(rows, i, o, |a, d| dy[a * o + d], |d, b| w[d * i + b]);
            let mut dx = data(rows * i, 6);
            b16::input_grad(kern, &dy, rows, &w, o, i, &mut dx, false);
            close(
                &dx,
                &want,
                &mag,
                o,
                &format!("{kern:?} input_grad {rows}x{i}x{o}"),
            );
            let before = dx.clone();
            b16::input_grad(kern, &dy, rows, &w, o, i, &mut dx, true);
            let twice: Vec<f64> = before
                .iter()
                .zip(&want)
                .map(|(&b, &w)| f64::from(b) + w)
                .collect();
            close(&dx, &twice, &mag, o, &format!("{kern:?} input_grad added"));
        }
    }
}

#[test]
fn weight_grad_tiles_are_the_rounded_product() {
    for kern in Kernel::available() {
        for (rows, i, o) in SHAPES {
            let (dy, x) = (data(rows * o, 7), data(rows * i, 8));
            let g = WeightGrad::new(kern, &x, rows, i);
            let (want, mag) = reference(o, i, rows, |a, d| dy[d * o + a], |d, b| x[d * i + b]);
            for out in [0..o, o / 3..o] {
                let mut dw = vec![f32::NAN; out.len() * i];
                let mut db = vec![f32::NAN; out.len()];
                g.tile(&dy, o, out.clone(), &mut dw, Some(&mut db));
                // The bias's gradient: f32 sums over the rows in order, of the values unrounded.
                let sums: Vec<f32> = out
                    .clone()
                    .map(|c| (0..rows).fold(0.0f32, |s, r| s + dy[r * o + c]))
                    .collect();
                assert!(db == sums, "{kern:?} bias {rows}x{o} {out:?}");
                let mut without = vec![f32::NAN; dw.len()];
                g.tile(&dy, o, out.clone(), &mut without, None);
                assert!(without == dw);
                let range = out.start * i..out.end * i;
                close(
                    &dw,
                    &want[range.clone()],
                    &mag[range],
                    rows,
                    &format!("{kern:?} weight_grad {rows}x{i}x{o} {out:?}"),
                );
            }
        }
    }
}

/// The thread count changes nothing: the same bits from a one-thread pool.
#[test]
fn one_thread_gives_the_same_bits() {
    let (rows, i, o) = (64, 300, 517);
    let (x, w) = (data(rows * i, 9), data(o * i, 10));
    let run = || {
        let mut y = vec![0.0; rows * o];
        b16::linear(Kernel::detect(), &x, rows, i, &w, o, None, &mut y);
        let mut dx = vec![0.0; rows * i];
        b16::input_grad(Kernel::detect(), &y, rows, &w, o, i, &mut dx, false);
        let (mut dw, mut db) = (vec![0.0; o * i], vec![0.0; o]);
        WeightGrad::new(Kernel::detect(), &x, rows, i).tile(&y, o, 0..o, &mut dw, Some(&mut db));
        (y, dx, dw, db)
    };
    let many = run();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(run);
    assert!(many == one);
}
