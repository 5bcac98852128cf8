//! Readers and writers: npz archives, meshes, Ego-Exo4D and OpenPose files.
//!
//! One small module per format. Every reader validates its input and reports bad data as
//! [`crate::Error::Invalid`] naming the file and the field (CSV line and column, JSON path, npz
//! key); every writer writes atomically and produces what the matching reader accepts.

pub mod atomic;
pub mod bvh;
pub mod caliscope_points;
pub mod camera_pose;
pub mod cameras_npz;
pub mod ego_pose;
pub mod fit_npz;
pub mod frames;
pub mod gltf;
pub mod gopro_calibs;
pub mod json;
pub mod keypoint_layout;
pub mod manifest;
pub mod mesh;
pub mod npz;
pub mod openpose;
pub mod plot;
pub mod png;
pub mod pose2sim_calib;
pub mod qualisys_calib;
pub mod released;
pub mod table;
pub mod takes_json;
pub mod timesync;
pub mod trajectory;
pub mod tri_npz;

/// The whole text of the file `path`, which must be at most `max_bytes` long (`what` says what
/// it is in the error for a larger one, which is refused before it is read).
pub fn read_text(
    path: &std::path::Path,
    max_bytes: u64,
    what: &str,
) -> crate::error::Result<String> {
    use crate::error::Error;
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.len() > max_bytes {
        return Err(Error::invalid(
            path.display(),
            "file",
            format!("{what} of at most {max_bytes} bytes, found {}", meta.len()),
        ));
    }
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}
