//! Long-term heat maps and time series of road users on the bird's-eye-view grid.
