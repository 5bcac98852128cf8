//! The sparsity of a frame's part of the normal equations, shared by both backends (the GPU gets
//! these tables uploaded; the CPU stores its frame blocks in the same layout).
//!
//! A fit point depends on the translation and on the rotations of the joints that move it (its
//! joints' ancestors, and for vertex keypoints every skinning joint's ancestors and the joints
//! whose pose blend shapes move it). Its Jacobian is a row of 3 x 3 blocks, one per such block:
//! an [`Entry`]. The frame block H_tt then only has 3 x 3 blocks (bi, bj) for block pairs that
//! share a point, plus the diagonal (priors, smoothness, damping) and, with a Gaussian pose prior,
//! every pair of blocks the prior covers. Those pairs are stored, sorted by (bj, bi) with
//! bi <= bj, so that a stage freeing the first B blocks uses exactly the first
//! [`Pattern::pairs_below`]`(B)` of them. Each pair lists its "triples": the two entries of every
//! point that depends on both of its blocks, so that H_tt is assembled from Jacobian blocks
//! computed once per linearisation.

use super::kinematics::FitModel;
use super::layout::{joint_block, BLOCKS};
use super::points::NUM_POINTS;
use crate::model::NUM_JOINTS;

/// Marks a block pair outside the pattern.
pub const NONE: u32 = u32::MAX;

/// One non-zero 3 x 3 block of a fit point's Jacobian.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Entry {
    /// The fit point (67 keypoints, then the head).
    pub point: u32,
    /// The block (0 translation, 1 + j joint j).
    pub block: u32,
}

/// The tables.
#[derive(Clone, Debug, PartialEq)]
pub struct Pattern {
    /// Jacobian entries, sorted by point, then block.
    pub entries: Vec<Entry>,
    /// Per point, its entries `point_entries[k]..point_entries[k + 1]`.
    pub point_entries: Vec<u32>,
    /// Per block, the entries of that block: `block_entries[block_start[b]..block_start[b + 1]]`.
    pub block_entries: Vec<u32>,
    /// Offsets into `block_entries` (BLOCKS + 1).
    pub block_start: Vec<u32>,
    /// Stored block pairs (bi, bj), bi <= bj, sorted by (bj, bi).
    pub pairs: Vec<(u32, u32)>,
    /// Index of pair (bi, bj) (bi <= bj) in `pairs`, or [`NONE`]; row-major BLOCKS x BLOCKS.
    pub pair_index: Vec<u32>,
    /// Per pair, its triples `triples[pair_start[p]..pair_start[p + 1]]`.
    pub pair_start: Vec<u32>,
    /// (entry of block bi, entry of block bj) of one point.
    pub triples: Vec<(u32, u32)>,
    /// Per point, the blocks it depends on as a bit mask (bit b for block b).
    pub point_blocks: Vec<u64>,
}

impl Pattern {
    /// The pattern of points `combos` (each a combination of model joints) on model `fm`, with a
    /// Gaussian pose prior over the first `prior_dim` pose values (0 for none).
    pub fn new(fm: &FitModel, combos: &[Vec<(usize, f64)>], prior_dim: usize) -> Self {
        assert_eq!(combos.len(), NUM_POINTS, "one combination per fit point");
        let point_blocks: Vec<u64> = combos
            .iter()
            .map(|combo| {
                let deps = combo.iter().fold(0u64, |m, &(j, _)| m | fm.depends[j]);
                1 | (deps << 1)
            })
            .collect();
        let mut entries = Vec::new();
        let mut point_entries = vec![0u32];
        for (k, &mask) in point_blocks.iter().enumerate() {
            for b in 0..BLOCKS {
                if mask & (1 << b) != 0 {
                    entries.push(Entry {
                        point: k as u32,
                        block: b as u32,
                    });
                }
            }
            point_entries.push(entries.len() as u32);
        }
        let mut block_entries = Vec::with_capacity(entries.len());
        let mut block_start = vec![0u32];
        for b in 0..BLOCKS {
            block_entries.extend(
                entries
                    .iter()
                    .enumerate()
                    .filter(|(_, e)| e.block as usize == b)
                    .map(|(i, _)| i as u32),
            );
            block_start.push(block_entries.len() as u32);
        }
        // Which pairs are non-zero.
        let mut used = vec![false; BLOCKS * BLOCKS];
        for &mask in &point_blocks {
            for bi in 0..BLOCKS {
                for bj in bi..BLOCKS {
                    if mask & (1 << bi) != 0 && mask & (1 << bj) != 0 {
                        used[bi * BLOCKS + bj] = true;
                    }
                }
            }
        }
        for b in 0..BLOCKS {
            used[b * BLOCKS + b] = true;
        }
        let prior_blocks = prior_dim.div_ceil(3);
        for bi in 0..prior_blocks {
            for bj in bi..prior_blocks {
                used[joint_block(1 + bi) * BLOCKS + joint_block(1 + bj)] = true;
            }
        }
        let mut pairs = Vec::new();
        for bj in 0..BLOCKS {
            for bi in 0..=bj {
                if used[bi * BLOCKS + bj] {
                    pairs.push((bi as u32, bj as u32));
                }
            }
        }
        let mut pair_index = vec![NONE; BLOCKS * BLOCKS];
        for (p, &(bi, bj)) in pairs.iter().enumerate() {
            pair_index[bi as usize * BLOCKS + bj as usize] = p as u32;
        }
        let entry_of = |k: usize, b: usize| -> Option<u32> {
            let r = point_entries[k] as usize..point_entries[k + 1] as usize;
            r.into_iter()
                .find(|&e| entries[e].block as usize == b)
                .map(|e| e as u32)
        };
        let mut pair_start = vec![0u32];
        let mut triples = Vec::new();
        for &(bi, bj) in &pairs {
            for k in 0..NUM_POINTS {
                if let (Some(a), Some(c)) = (entry_of(k, bi as usize), entry_of(k, bj as usize)) {
                    triples.push((a, c));
                }
            }
            pair_start.push(triples.len() as u32);
        }
        Pattern {
            entries,
            point_entries,
            block_entries,
            block_start,
            pairs,
            pair_index,
            pair_start,
            triples,
            point_blocks,
        }
    }

    /// Stored pairs.
    pub fn num_pairs(&self) -> usize {
        self.pairs.len()
    }

    /// The index of pair (bi, bj) in either order, if stored.
    pub fn pair(&self, bi: usize, bj: usize) -> Option<usize> {
        let (a, b) = if bi <= bj { (bi, bj) } else { (bj, bi) };
        let p = self.pair_index[a * BLOCKS + b];
        (p != NONE).then_some(p as usize)
    }

    /// How many leading pairs lie within the first `blocks` blocks.
    pub fn pairs_below(&self, blocks: usize) -> usize {
        self.pairs
            .iter()
            .take_while(|&&(_, bj)| (bj as usize) < blocks)
            .count()
    }

    /// The entries of point `k`.
    pub fn point(&self, k: usize) -> std::ops::Range<usize> {
        self.point_entries[k] as usize..self.point_entries[k + 1] as usize
    }

    /// Joints in kinematic-tree levels: level 0 the root, level d the joints d steps below it.
    pub fn joint_levels() -> Vec<Vec<usize>> {
        let mut depth = [0usize; NUM_JOINTS];
        for j in 1..NUM_JOINTS {
            depth[j] = depth[crate::model::PARENTS[j] as usize] + 1;
        }
        let levels = depth.iter().max().map_or(0, |d| d + 1);
        (0..levels)
            .map(|d| (0..NUM_JOINTS).filter(|&j| depth[j] == d).collect())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::points;
    use crate::model::synth;

    #[test]
    fn pattern_covers_every_shared_dependency() {
        let fm = FitModel::new(&synth::model(0));
        let combos = points::combinations(false);
        let p = Pattern::new(&fm, &combos, 0);
        // Pairs are sorted by (bj, bi), so stage prefixes are prefixes of the list.
        for w in p.pairs.windows(2) {
            assert!((w[0].1, w[0].0) < (w[1].1, w[1].0));
        }
        assert_eq!(p.pairs_below(BLOCKS), p.num_pairs());
        assert!(p.pairs[..p.pairs_below(2)].iter().all(|&(_, bj)| bj < 2));
        // Every point's every pair of blocks is stored and lists that point.
        for k in 0..NUM_POINTS {
            for a in p.point(k) {
                for c in p.point(k) {
                    let (ba, bc) = (p.entries[a].block as usize, p.entries[c].block as usize);
                    if ba > bc {
                        continue;
                    }
                    let q = p.pair(ba, bc).expect("pair stored");
                    let r = p.pair_start[q] as usize..p.pair_start[q + 1] as usize;
                    assert!(p.triples[r].contains(&(a as u32, c as u32)));
                }
            }
        }
        // The tree keeps H_tt sparse: well under half of the 1431 block pairs.
        assert!(p.num_pairs() < 1431 / 2, "{} pairs", p.num_pairs());
        // A pose prior over the body fills its blocks.
        let q = Pattern::new(&fm, &combos, 63);
        for bi in 2..23 {
            for bj in bi..23 {
                assert!(q.pair(bi, bj).is_some());
            }
        }
        let levels = Pattern::joint_levels();
        assert_eq!(levels[0], vec![0]);
        assert_eq!(levels.iter().map(|l| l.len()).sum::<usize>(), NUM_JOINTS);
    }
}
