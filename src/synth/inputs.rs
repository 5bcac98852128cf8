//! A synthetic take as stage inputs, without going through files.

use super::SynthTake;
use crate::geometry::camera::CameraTable;
use crate::model::NUM_KEYPOINTS;
use ndarray::Array4;

impl SynthTake {
    /// The cameras as a static table.
    pub fn camera_table(&self) -> CameraTable {
        CameraTable::fixed(
            self.cameras.iter().map(|(_, c)| *c).collect(),
            self.motion.frames(),
        )
    }

    /// The wearer's detections (V, T, 67, 3): x, y, confidence; (0, 0, 0) where not reported.
    pub fn wearer_keypoints(&self) -> Array4<f32> {
        let (v_n, t_n) = (self.cameras.len(), self.motion.frames());
        let mut kp = Array4::<f32>::zeros((v_n, t_n, NUM_KEYPOINTS, 3));
        for v in 0..v_n {
            for t in 0..t_n {
                if let Some(w) = self.detections.wearer[v][t] {
                    for (k, p) in self.detections.people[v][t][w].iter().enumerate() {
                        for c in 0..3 {
                            kp[[v, t, k, c]] = p[c] as f32;
                        }
                    }
                }
            }
        }
        kp
    }

    /// The head (Aria device position) per frame.
    pub fn head_track(&self) -> Vec<Option<[f64; 3]>> {
        self.device_poses
            .iter()
            .map(|d| Some(d.t_world_device))
            .collect()
    }
}
