// Constants of the model's layout, shared by the matcher's shaders.

const NEG: f32 = -1e30;   // -infinity for running maxima (exp(NEG - m) is 0, never NaN)
const D4: u32 = 16u;      // head width / 4 (64-wide heads in vec4)
const ROW4: u32 = 64u;    // state width / 4 (256-wide states in vec4)
