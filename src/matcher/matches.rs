//! What the matcher returns.

/// The matcher's result, over the original point indices (batch size 1).
#[derive(Clone, Debug, PartialEq)]
pub struct Matches {
    /// Matched pairs (i in image 0, j in image 1), by increasing i.
    pub matches: Vec<[u32; 2]>,
    /// Score of each pair (exp of its log-assignment).
    pub scores: Vec<f32>,
    /// For each point of image 0, its match in image 1 or −1 (official `matches0`).
    pub matches0: Vec<i32>,
    /// For each point of image 1, its match in image 0 or −1 (official `matches1`).
    pub matches1: Vec<i32>,
    /// Official `matching_scores0`: exp(max_j P_ij) for mutual nearest neighbours (also below
    /// the threshold), else 0.
    pub scores0: Vec<f32>,
    /// Official `matching_scores1`.
    pub scores1: Vec<f32>,
    /// Number of layers run (official `stop`): the assignment head of layer `stop_layer − 1`
    /// produced the matches.
    pub stop_layer: usize,
    /// For each point of image 0, the number of layers it took part in before it was pruned
    /// (official `prune0`; all `n_layers` when pruning is off, as official).
    pub prune0: Vec<u32>,
    /// Same for image 1 (official `prune1`).
    pub prune1: Vec<u32>,
}

impl Matches {
    /// The result for inputs with no points on one side.
    pub(crate) fn empty(m: usize, n: usize) -> Self {
        Self {
            matches: Vec::new(),
            scores: Vec::new(),
            matches0: vec![-1; m],
            matches1: vec![-1; n],
            scores0: vec![0.0; m],
            scores1: vec![0.0; n],
            stop_layer: 0,
            prune0: vec![0; m],
            prune1: vec![0; n],
        }
    }

    /// Fills `matches` and `scores` from `matches0`/`scores0`.
    pub(crate) fn collect_pairs(&mut self) {
        self.matches.clear();
        self.scores.clear();
        for (i, &j) in self.matches0.iter().enumerate() {
            if j >= 0 {
                self.matches.push([i as u32, j as u32]);
                self.scores.push(self.scores0[i]);
            }
        }
    }
}

/// Intermediate tensors of a forward pass, for debugging and parity tests.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// States after `input_proj`, per image `[n, 256]`.
    pub input: [Vec<f32>; 2],
    /// Positional encodings per image `[n, 32, 2]` as (cos, sin) per frequency.
    pub encoding: [Vec<f32>; 2],
    /// One entry per layer run.
    pub layers: Vec<LayerTrace>,
    /// The final `[M'+1, N'+1]` log-assignment over the surviving points, when asked for.
    pub log_assignment: Option<Vec<f32>>,
}

/// What one layer left behind.
#[derive(Clone, Debug, Default)]
pub struct LayerTrace {
    /// Live states `[n', 256]` of each image after the layer.
    pub states: [Vec<f32>; 2],
    /// Original index of each live point.
    pub index: [Vec<u32>; 2],
    /// Token confidence σ(·) of each live point (empty after the last layer).
    pub confidence: [Vec<f32>; 2],
    /// σ(matchability) of each live point (empty after the last layer).
    pub matchability: [Vec<f32>; 2],
}
