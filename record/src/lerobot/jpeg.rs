//! JPEG camera images in datasets: a camera's own MJPEG frames are stored as it sent
//! them (LeRobot's `image` features hold any image file's bytes; its loader decodes
//! them with PIL), and read back here (zune-jpeg).

use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

use crate::episode::CameraImage;

/// Whether `bytes` start like a JPEG file (SOI marker).
pub(crate) fn is_jpeg(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0xFF, 0xD8])
}

fn decoder(bytes: &[u8], width: usize, height: usize) -> Result<JpegDecoder<ZCursor<&[u8]>>, String> {
    let options =
        DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB).set_max_width(width).set_max_height(height);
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
    let rgb = decoder(bytes, width, height)?.decode().map_err(|e| format!("JPEG: {e:?}"))?;
    if rgb.len() != width * height * 3 {
        return Err(format!("JPEG: {} bytes decoded for {width}x{height} RGB", rgb.len()));
    }
    Ok(CameraImage::from_rgb(width, height, rgb))
}
