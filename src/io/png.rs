//! PNG output: RGB images written atomically (overlays, grids, plots).

use crate::error::{Error, Result};
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::RgbImage;
use std::path::Path;

fn write_with(path: &Path, img: &RgbImage, c: CompressionType, f: FilterType) -> Result<()> {
    use image::ImageEncoder;
    let mut out = crate::io::atomic::AtomicFile::create(path)?;
    PngEncoder::new_with_quality(out.writer(), c, f)
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| Error::io(path, std::io::Error::other(e)))?;
    out.commit()
}

/// Writes `img` to `path` atomically, with fast compression (for rendered frames, where speed
/// matters more than a few percent of file size).
pub fn write_png(path: &Path, img: &RgbImage) -> Result<()> {
    write_with(path, img, CompressionType::Fast, FilterType::Sub)
}

/// Writes `img` to `path` atomically, compressed as well as the encoder can (for charts and
/// other images written once).
pub fn write_png_compact(path: &Path, img: &RgbImage) -> Result<()> {
    write_with(path, img, CompressionType::Best, FilterType::Adaptive)
}
