// Scalar functions WGSL lacks, as torch defines them.

fn sigmoid(v: f32) -> f32 {
    return 1.0 / (1.0 + exp(-v));
}

// logσ(x) = min(x, 0) - log(1 + e^-|x|), as torch's logsigmoid (no overflow for large |x|).
fn log_sigmoid(x: f32) -> f32 {
    return min(x, 0.0) - log(1.0 + exp(-abs(x)));
}

// torch.selu: λ·x above 0, λ·α·(eˣ − 1) below (torch uses expm1; the difference near 0 is
// below f32's absolute resolution there).
const SELU_ALPHA: f32 = 1.6732632423543772848170429916717;
const SELU_SCALE: f32 = 1.0507009873554804934193349852946;
fn selu(x: f32) -> f32 {
    return SELU_SCALE * select(SELU_ALPHA * (exp(x) - 1.0), x, x > 0.0);
}
