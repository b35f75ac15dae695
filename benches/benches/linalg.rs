//! The design card's linear-algebra crates side by side on our two dense kernels: the
//! descriptor product of exact nearest-neighbour matching (f32, a 256-query tile against a
//! satellite image's descriptors: nalgebra's `gemm` → matrixmultiply, as in
//! `traffic_calib::auto::match_features`, vs faer's `matmul`), and the DLT's 9×9 symmetric
//! eigenproblem (nalgebra's static `SymmetricEigen` vs faer's `self_adjoint_eigen`).

use criterion::{Criterion, criterion_group, criterion_main};
use faer::{Accum, Mat, MatRef, Par, Side};
use nalgebra::{DMatrix, SMatrix, SymmetricEigen};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

fn descriptors(rng: &mut ChaCha8Rng, n: usize, dim: usize) -> Vec<f32> {
    (0..n * dim).map(|_| rng.random_range(0.0..255.0)).collect()
}

fn bench_descriptor_product(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut group = c.benchmark_group("descriptor_product");
    group.sample_size(20);
    // SIFT (128-D) against 8000 satellite keypoints; XFeat (64-D) against 4096.
    for (name, dim, nt) in [("sift_256x8000", 128, 8000), ("xfeat_256x4096", 64, 4096)] {
        let q = descriptors(&mut rng, 256, dim);
        let t = descriptors(&mut rng, nt, dim);
        group.bench_function(format!("nalgebra_{name}"), |b| {
            let tm = DMatrix::from_column_slice(dim, nt, &t);
            let qm = DMatrix::from_row_slice(256, dim, &q);
            let mut s = DMatrix::<f32>::zeros(256, nt);
            b.iter(|| {
                s.gemm(1.0, &qm, &tm, 0.0);
                black_box(s[(0, 0)])
            })
        });
        group.bench_function(format!("faer_{name}"), |b| {
            let tm = MatRef::from_column_major_slice(&t, dim, nt);
            let qm = MatRef::from_row_major_slice(&q, 256, dim);
            let mut s = Mat::<f32>::zeros(256, nt);
            b.iter(|| {
                faer::linalg::matmul::matmul(s.as_mut(), Accum::Replace, qm, tm, 1.0, Par::Seq);
                black_box(s[(0, 0)])
            })
        });
    }
    group.finish();
}

fn bench_dlt_eigen(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    // AᵀA of a DLT: symmetric positive semi-definite 9×9.
    let a: Vec<f64> = (0..500 * 9).map(|_| rng.random_range(-1.0..1.0)).collect();
    let am = DMatrix::from_row_slice(500, 9, &a);
    let ata = am.transpose() * &am;
    let fixed = SMatrix::<f64, 9, 9>::from_iterator(ata.iter().copied());
    let mut group = c.benchmark_group("dlt_eigen_9x9");
    group.bench_function("nalgebra_static", |b| {
        b.iter(|| black_box(SymmetricEigen::new(black_box(fixed)).eigenvalues[0]))
    });
    let fm = Mat::<f64>::from_fn(9, 9, |i, j| ata[(i, j)]);
    group.bench_function("faer", |b| {
        b.iter(|| {
            let evd = black_box(&fm)
                .self_adjoint_eigen(Side::Lower)
                .expect("a symmetric matrix has an eigendecomposition");
            black_box(evd.S().column_vector()[0])
        })
    });
    group.finish();
}

criterion_group!(benches, bench_descriptor_product, bench_dlt_eigen);
criterion_main!(benches);
