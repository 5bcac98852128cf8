//! The unknowns of the fit and their layout.
//!
//! Per frame: 53 blocks of 3 (block 0 the translation, block 1 + j the rotation of joint j, with
//! j = 0 the root): 159 values. Per take: 16 betas. Rotations are updated on the right,
//! R <- R exp([d]x), so a frame's step is (translation, d_0, ..., d_51).

use crate::model::{NUM_BETAS, NUM_JOINTS};

/// Blocks per frame: translation and 52 joint rotations.
pub const BLOCKS: usize = 1 + NUM_JOINTS;
/// Unknowns per frame.
pub const FRAME_DIM: usize = 3 * BLOCKS;
/// Shape unknowns per take.
pub const BETA_DIM: usize = NUM_BETAS;
/// Columns of a keypoint Jacobian: the frame's unknowns, then the betas.
pub const JAC_DIM: usize = FRAME_DIM + BETA_DIM;

/// Block of joint `j`'s rotation.
pub const fn joint_block(j: usize) -> usize {
    1 + j
}

/// Which unknowns a stage optimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Active {
    /// Per block (translation, joints 0..51).
    pub blocks: [bool; BLOCKS],
    /// The betas.
    pub betas: bool,
}

impl Active {
    /// Translation and root orientation only.
    pub fn root() -> Self {
        let mut blocks = [false; BLOCKS];
        blocks[0] = true;
        blocks[joint_block(0)] = true;
        Active {
            blocks,
            betas: false,
        }
    }

    /// Translation, root and the 21 body joints.
    pub fn body() -> Self {
        let mut blocks = [false; BLOCKS];
        for b in blocks.iter_mut().take(joint_block(21) + 1) {
            *b = true;
        }
        Active {
            blocks,
            betas: false,
        }
    }

    /// Everything, with or without the betas.
    pub fn all(betas: bool) -> Self {
        Active {
            blocks: [true; BLOCKS],
            betas,
        }
    }

    /// Indices of the active frame unknowns.
    pub fn frame_indices(&self) -> Vec<usize> {
        (0..FRAME_DIM).filter(|i| self.blocks[i / 3]).collect()
    }
}
