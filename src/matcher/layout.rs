//! A batch's pairs on the GPU and what each does after a layer, as pure functions: every pair
//! keeps its own early exit and pruning (paper 3.3), the rules of `super::decisions` applied to
//! its own counts. The host side of `shaders/shared/pairs.wgsl`.
//!
//! Each side (image 0s, image 1s) holds its pairs' points back to back, each pair from a
//! multiple of [`PAIR_ALIGN`] rows. After a layer that decides, a pair goes on (pruned or
//! not), stops, or is emptied by its pruning; the compaction then packs the pairs that go on
//! to the front, so stopped pairs and pruned points cost nothing in later layers.

use crate::matcher::config::MatcherConfig;
use crate::matcher::decisions::{should_exit, should_prune};
use crate::matcher::kernels::confidence::ImageCounts;
use crate::matcher::kernels::pairs::{How, Pair, PAIR_ALIGN};

/// Rows a pair's image of `n` points takes on its side.
pub(crate) fn rows(n: u32) -> u32 {
    n.div_ceil(PAIR_ALIGN) * PAIR_ALIGN
}

/// What a pair does after a layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Step {
    /// On to the next layer with `kept` points per image, each image pruned or not.
    Go { kept: [u32; 2], prune: [bool; 2] },
    /// Stops here: the assignment head of this layer gives its matches.
    Exit,
    /// Its pruning left an image without points: it stops after the pruning (whose counters
    /// count), without matches, as the official code does.
    Emptied { kept: [u32; 2], prune: [bool; 2] },
}

impl Step {
    /// Whether the pair's points stay where they are.
    fn stays(&self) -> bool {
        matches!(
            self,
            Step::Go {
                prune: [false, false],
                ..
            }
        )
    }
}

/// The official rules for one pair of `n` live points (`total` originally) after `layer`;
/// `counts` are its counts when the layer decides (it may stop or prune), `None` otherwise.
pub(crate) fn step(
    cfg: &MatcherConfig,
    layer: usize,
    (n, total): ([u32; 2], u32),
    counts: Option<[ImageCounts; 2]>,
) -> Step {
    if layer + 1 >= cfg.n_layers {
        return Step::Exit;
    }
    let Some(c) = counts else {
        return Step::Go {
            kept: n,
            prune: [false; 2],
        };
    };
    if should_exit(cfg, layer, c[0].unconfident + c[1].unconfident, total) {
        return Step::Exit;
    }
    let prune = [0, 1].map(|i| should_prune(cfg, layer, n[i]));
    let kept = [0, 1].map(|i| if prune[i] { c[i].kept } else { n[i] });
    if kept.contains(&0) {
        Step::Emptied { kept, prune }
    } else {
        Step::Go { kept, prune }
    }
}

/// A pair's place in a [`Layout`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Entry {
    /// The pair's index in the batch.
    pub id: usize,
    /// Points of each image.
    pub n: [u32; 2],
    /// First row of each image.
    pub start: [u32; 2],
    /// Whether it runs the layer; an emptied pair keeps its rows until the next compaction.
    pub live: bool,
}

/// Where a batch's pairs are on both sides.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Layout {
    pub entries: Vec<Entry>,
    /// Rows of each side (up to the end of the last pair).
    pub rows: [u32; 2],
}

/// What follows a layer: the pairs that stop (their head), the compaction, the next layout.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Transition {
    /// The pairs that stop here, as the head's table, and their ids.
    pub exits: (Vec<Pair>, Vec<usize>),
    /// The compaction over every entry of the layout, when any point moves.
    pub moves: Option<Vec<Pair>>,
    /// The layout after it (the same one when nothing moves).
    pub next: Layout,
    /// The ids of the pairs that the pruning emptied.
    pub emptied: Vec<usize>,
}

impl Layout {
    /// Pairs `(id, points per image)` back to back, all live.
    pub fn new(pairs: impl IntoIterator<Item = (usize, [u32; 2])>) -> Self {
        let entries = pairs
            .into_iter()
            .map(|(id, n)| Entry {
                id,
                n,
                start: [0; 2],
                live: true,
            })
            .collect();
        Self::place(entries)
    }

    fn place(mut entries: Vec<Entry>) -> Self {
        let mut rows = [0u32; 2];
        for e in &mut entries {
            e.start = rows;
            rows = [0, 1].map(|i| rows[i] + self::rows(e.n[i]));
        }
        Self { entries, rows }
    }

    /// The live pairs.
    pub fn live(&self) -> impl Iterator<Item = &Entry> {
        self.entries.iter().filter(|e| e.live)
    }

    /// The table of the live pairs, in order.
    pub fn table(&self) -> Vec<Pair> {
        self.live().map(|e| Pair::sized(e.n).at(e.start)).collect()
    }

    /// The most points of each image over the live pairs.
    pub fn most(&self) -> [u32; 2] {
        self.live()
            .fold([0; 2], |m, e| [m[0].max(e.n[0]), m[1].max(e.n[1])])
    }

    /// What follows a layer whose live pairs, in order, take `steps`.
    pub fn after(&self, steps: &[Step]) -> Transition {
        assert_eq!(steps.len(), self.live().count(), "one step per live pair");
        let mut exits = (Vec::new(), Vec::new());
        let mut emptied = Vec::new();
        let mut next = Vec::new();
        // Per entry: how each image moves (dead entries and stopped pairs are dropped).
        let mut how = Vec::with_capacity(self.entries.len());
        let mut steps = steps.iter();
        let mut moved = self.entries.iter().any(|e| !e.live);
        for e in &self.entries {
            let step = match e.live {
                true => *steps.next().expect("counted above"),
                false => Step::Exit,
            };
            moved |= !step.stays();
            match step {
                Step::Exit => {
                    if e.live {
                        exits.0.push(Pair::sized(e.n).at(e.start));
                        exits.1.push(e.id);
                    }
                    how.push([How::Drop; 2]);
                }
                Step::Go { kept, prune } | Step::Emptied { kept, prune } => {
                    let live = matches!(step, Step::Go { .. });
                    if !live {
                        emptied.push(e.id);
                    }
                    how.push(prune.map(|p| if p { How::Prune } else { How::Carry }));
                    next.push(Entry {
                        id: e.id,
                        n: kept,
                        start: [0; 2],
                        live,
                    });
                }
            }
        }
        let next = Self::place(next);
        let moves = moved.then(|| {
            let mut at = next.entries.iter();
            self.entries
                .iter()
                .zip(how)
                .map(|(e, how)| {
                    let dest = match how[0] {
                        How::Drop => [0; 2],
                        _ => at.next().expect("one entry per survivor").start,
                    };
                    Pair {
                        start: e.start,
                        n: e.n,
                        next: dest,
                        how: how.map(|h| h as u32),
                    }
                })
                .collect()
        });
        let next = if moved { next } else { self.clone() };
        Transition {
            exits,
            moves,
            next,
            emptied,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(unconfident: [u32; 2], kept: [u32; 2]) -> Option<[ImageCounts; 2]> {
        Some([0, 1].map(|i| ImageCounts {
            unconfident: unconfident[i],
            kept: kept[i],
        }))
    }

    #[test]
    fn each_pair_follows_its_own_counts() {
        let cfg = MatcherConfig::default();
        // 9 of 200 unconfident: 95.5 % confident, this pair stops.
        let exit = step(&cfg, 0, ([100, 100], 200), counts([5, 4], [60, 70]));
        assert_eq!(exit, Step::Exit);
        // 40 unconfident: it goes on, both images pruned to their kept points.
        let go = step(&cfg, 0, ([100, 100], 200), counts([20, 20], [60, 70]));
        assert_eq!(
            go,
            Step::Go {
                kept: [60, 70],
                prune: [true, true]
            }
        );
        // Pruned points count as confident: the original 200 stay the total.
        assert_eq!(
            step(&cfg, 3, ([10, 10], 200), counts([5, 4], [10, 10])),
            Step::Exit
        );
        // Nothing kept in image 1: stopped after the pruning, without matches.
        assert_eq!(
            step(&cfg, 1, ([50, 3], 200), counts([30, 3], [20, 0])),
            Step::Emptied {
                kept: [20, 0],
                prune: [true, true]
            }
        );
        // A layer that does not decide carries every point; the last always stops.
        assert_eq!(
            step(&cfg, 2, ([50, 3], 200), None),
            Step::Go {
                kept: [50, 3],
                prune: [false; 2]
            }
        );
        assert_eq!(step(&cfg, 8, ([50, 3], 200), None), Step::Exit);
        // Images below prune_min_points are never pruned.
        let few = MatcherConfig {
            prune_min_points: 80,
            ..cfg
        };
        assert_eq!(
            step(&few, 0, ([100, 70], 170), counts([30, 30], [60, 50])),
            Step::Go {
                kept: [60, 70],
                prune: [true, false]
            }
        );
    }

    #[test]
    fn pairs_start_on_tiles_and_compact_to_the_front() {
        let l = Layout::new([(0, [100, 1]), (1, [64, 200]), (2, [1, 65])]);
        let starts: Vec<_> = l.entries.iter().map(|e| e.start).collect();
        assert_eq!(starts, [[0, 0], [128, 64], [192, 320]]);
        assert_eq!(l.rows, [256, 448]);
        assert_eq!(l.most(), [100, 200]);
        let steps = [
            Step::Exit,
            Step::Go {
                kept: [10, 200],
                prune: [true, false],
            },
            Step::Emptied {
                kept: [1, 0],
                prune: [false, true],
            },
        ];
        let t = l.after(&steps);
        assert_eq!(t.exits.1, [0]);
        assert_eq!(t.exits.0[0].n, [100, 1]);
        assert_eq!(t.emptied, [2]);
        let moves = t.moves.expect("points move");
        let how = |m: &Pair| m.how.map(|h| h as u8);
        assert_eq!(how(&moves[0]), [How::Drop as u8; 2]);
        assert_eq!(moves[1].next, [0, 0]);
        assert_eq!(how(&moves[1]), [How::Prune as u8, How::Carry as u8]);
        assert_eq!(moves[2].next, [64, 256]);
        // The emptied pair keeps its rows until the next compaction, outside the tables.
        assert_eq!(t.next.rows, [128, 256]);
        assert_eq!(t.next.table().len(), 1);
        let again = t.next.after(&[Step::Go {
            kept: [10, 200],
            prune: [false; 2],
        }]);
        let moves = again.moves.expect("the emptied pair's rows are dropped");
        assert_eq!(how(&moves[1]), [How::Drop as u8; 2]);
        assert_eq!(again.next.rows, [64, 256]);
        // Nothing moves: the same layout, no compaction.
        let still = again.next.after(&[Step::Go {
            kept: [10, 200],
            prune: [false; 2],
        }]);
        assert!(still.moves.is_none());
        assert_eq!(still.next, again.next);
    }
}
