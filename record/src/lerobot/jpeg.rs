//! JPEG camera images in datasets: a camera's own MJPEG frames are stored as it sent
//! them (LeRobot's `image` features hold any image file's bytes; its loader decodes
//! them with PIL), and read back here (zune-jpeg).

use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::{DecoderOptions, JpegScale};

use crate::episode::CameraImage;

/// Whether `bytes` start like a JPEG file (SOI marker).
pub(crate) fn is_jpeg(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0xFF, 0xD8])
}

fn decoder(
    bytes: &[u8],
    width: usize,
    height: usize,
    scale: Option<JpegScale>,
) -> Result<JpegDecoder<ZCursor<&[u8]>>, String> {
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .set_max_width(width)
        .set_max_height(height)
        .jpeg_set_scale(scale);
    let mut d = JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    d.decode_headers().map_err(|e| format!("JPEG: {e:?}"))?;
    let info = d.info().ok_or("JPEG: no header")?;
    if (usize::from(info.width), usize::from(info.height)) != (width, height) {
        return Err(format!("JPEG: {}x{} px, the feature says {width}x{height}", info.width, info.height));
    }
    Ok(d)
}

/// Decodes a JPEG that the camera's feature says is `width` x `height` to RGB; a header
/// claiming another size is refused before anything is allocated for the pixels.
pub(crate) fn decode(bytes: &[u8], width: usize, height: usize) -> Result<CameraImage, String> {
    let rgb = decoder(bytes, width, height, None)?.decode().map_err(|e| format!("JPEG: {e:?}"))?;
    if rgb.len() != width * height * 3 {
        return Err(format!("JPEG: {} bytes decoded for {width}x{height} RGB", rgb.len()));
    }
    Ok(CameraImage { width, height, rgb, jpeg: None })
}

/// The image decoded at a reduced scale (longest side about 150 px or more, as LeRobot
/// thins images for its statistics), cheap enough for every recorded frame.
pub(crate) fn decode_for_stats(bytes: &[u8], width: usize, height: usize) -> Result<CameraImage, String> {
    let longest = width.max(height);
    let (scale, divisor) = match longest {
        0..300 => (None, 1),
        300..600 => (Some(JpegScale::Half), 2),
        600..1200 => (Some(JpegScale::Quarter), 4),
        _ => (Some(JpegScale::Eighth), 8),
    };
    let mut d = decoder(bytes, width, height, scale)?;
    let rgb = d.decode().map_err(|e| format!("JPEG: {e:?}"))?;
    let (w, h) = (width.div_ceil(divisor), height.div_ceil(divisor));
    if rgb.len() != w * h * 3 {
        return Err(format!("JPEG: {} bytes decoded at 1/{divisor} scale of {width}x{height}", rgb.len()));
    }
    Ok(CameraImage { width: w, height: h, rgb, jpeg: None })
}
