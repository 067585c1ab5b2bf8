// Scalar functions WGSL lacks, as torch defines them.

fn sigmoid(v: f32) -> f32 {
    return 1.0 / (1.0 + exp(-v));
}

// logσ(x) = min(x, 0) - log(1 + e^-|x|), as torch's logsigmoid (no overflow for large |x|).
fn log_sigmoid(x: f32) -> f32 {
    return min(x, 0.0) - log(1.0 + exp(-abs(x)));
}
