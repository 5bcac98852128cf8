//! The unknowns of the fit and their layout.
//!
//! Per frame: 53 blocks of 3 (block 0 the translation, block 1 + j the rotation of joint j, with
//! j = 0 the root): 159 values. Per take: 16 betas. Rotations are updated on the right,
//! R <- R exp([d]x), so a frame's step is (translation, d_0, ..., d_51).
//!
//! The blocks are ordered so that every stage frees a prefix of them: translation and root
//! (2 blocks), then the 21 body joints (23), then the hands (53). Both backends rely on that: a
//! stage's frame system is the leading `3 * blocks` rows and columns of the full one.

use crate::model::{NUM_BETAS, NUM_JOINTS};

/// Blocks per frame: translation and 52 joint rotations.
pub const BLOCKS: usize = 1 + NUM_JOINTS;
/// Unknowns per frame.
pub const FRAME_DIM: usize = 3 * BLOCKS;
/// Shape unknowns per take.
pub const BETA_DIM: usize = NUM_BETAS;
/// Columns of a keypoint Jacobian: the frame's unknowns, then the betas.
pub const JAC_DIM: usize = FRAME_DIM + BETA_DIM;
/// Right-hand-side columns of the frame solve: the 16 border columns, then the gradient.
pub const RHS_COLS: usize = BETA_DIM + 1;
/// Floats of a packed lower triangle of a frame's full system (159 x 160 / 2).
pub const PACKED_DIM: usize = FRAME_DIM * (FRAME_DIM + 1) / 2;

/// Block of joint `j`'s rotation.
pub const fn joint_block(j: usize) -> usize {
    1 + j
}

/// Index of entry (i, j), j <= i, of a packed lower triangle (row-major rows of length i + 1).
/// The index does not depend on the matrix size, so a leading principal block of a packed matrix
/// is itself packed.
#[inline]
pub const fn packed(i: usize, j: usize) -> usize {
    i * (i + 1) / 2 + j
}

/// Which unknowns a stage optimises: the first `blocks` blocks of every frame, and the betas.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Active {
    /// Leading blocks that are free (2: translation and root; 23: and the 21 body joints; 53: all).
    pub blocks: usize,
    /// The betas.
    pub betas: bool,
}

impl Active {
    /// Translation and root orientation only.
    pub fn root() -> Self {
        Active {
            blocks: joint_block(0) + 1,
            betas: false,
        }
    }

    /// Translation, root and the 21 body joints.
    pub fn body() -> Self {
        Active {
            blocks: joint_block(21) + 1,
            betas: false,
        }
    }

    /// Everything, with or without the betas.
    pub fn all(betas: bool) -> Self {
        Active {
            blocks: BLOCKS,
            betas,
        }
    }

    /// Nothing (cost evaluation only).
    pub fn none() -> Self {
        Active {
            blocks: 0,
            betas: false,
        }
    }

    /// Whether block `b` is free.
    #[inline]
    pub fn block(&self, b: usize) -> bool {
        b < self.blocks
    }

    /// Free unknowns per frame.
    pub fn n(&self) -> usize {
        3 * self.blocks
    }

    /// Free betas (16 or 0).
    pub fn nb(&self) -> usize {
        if self.betas {
            BETA_DIM
        } else {
            0
        }
    }

    /// Indices of the active frame unknowns (a prefix).
    pub fn frame_indices(&self) -> Vec<usize> {
        (0..self.n()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_index_is_row_major_lower() {
        let mut next = 0;
        for i in 0..FRAME_DIM {
            for j in 0..=i {
                assert_eq!(packed(i, j), next);
                next += 1;
            }
        }
        assert_eq!(next, PACKED_DIM);
        assert_eq!(Active::root().n(), 6);
        assert_eq!(Active::body().n(), 69);
        assert_eq!(Active::all(true).n(), FRAME_DIM);
    }
}
