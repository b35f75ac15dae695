//! Criterion benchmarks and side-by-side comparison scripts for Traffic-Net (see `benches/`).
