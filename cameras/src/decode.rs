//! Frames to the RGB images a policy or a dataset takes: JPEG decode (zune-jpeg) and
//! the resize to the policy's size (fast_image_resize, bilinear), padded as openpi's
//! `image_tools.resize_with_pad`.

use fast_image_resize::images::{Image, ImageRef};
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};
use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

use crate::error::CameraError;
use crate::frame::{Frame, PixelFormat};

/// An RGB image, row-major HWC, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

/// Decodes and resizes frames, keeping its buffers between calls (one per reader
/// thread).
pub struct FrameDecoder {
    resizer: Resizer,
    camera: String,
    /// The last resized frame: its sequence number, size and image.
    last: Option<(u64, usize, RgbImage)>,
}

impl FrameDecoder {
    /// A decoder for the frames of camera `camera` (named in its errors).
    pub fn new(camera: &str) -> FrameDecoder {
        FrameDecoder { resizer: Resizer::new(), camera: camera.to_string(), last: None }
    }

    /// `frame` as RGB at its own size. A JPEG whose header disagrees with the frame's
    /// size is an error, found before the pixels are allocated.
    pub fn rgb(&self, frame: &Frame) -> Result<RgbImage, CameraError> {
        match frame.format {
            PixelFormat::Rgb8 => {
                if frame.data.len() != frame.width * frame.height * 3 {
                    return Err(self
                        .error(frame, format!("{} bytes for {}x{} RGB", frame.data.len(), frame.width, frame.height)));
                }
                Ok(RgbImage { width: frame.width, height: frame.height, rgb: frame.data.to_vec() })
            }
            PixelFormat::Jpeg => decode_jpeg(&frame.data, frame.width, frame.height).map_err(|m| self.error(frame, m)),
        }
    }

    /// `frame` scaled to fit `size` x `size` keeping its aspect ratio, centred on black
    /// (openpi's `resize_with_pad`; the size openpi's ALOHA policies take is 224). The
    /// last result is kept: a 30 Hz camera's frame asked for again by the next 50 Hz
    /// observation is not decoded twice.
    pub fn resized_with_pad(&mut self, frame: &Frame, size: usize) -> Result<RgbImage, CameraError> {
        if let Some((seq, cached_size, image)) = &self.last
            && (*seq, *cached_size) == (frame.seq, size)
        {
            return Ok(image.clone());
        }
        // A full decode: zune-jpeg's scaled decodes (1/2, 1/4) measured slower here.
        let full = self.rgb(frame)?;
        let image = resize_with_pad(&full, size, &mut self.resizer).map_err(|m| self.error(frame, m))?;
        self.last = Some((frame.seq, size, image.clone()));
        Ok(image)
    }

    fn error(&self, frame: &Frame, message: String) -> CameraError {
        CameraError::Decode { camera: self.camera.clone(), seq: frame.seq, message }
    }
}

/// The size a JPEG's header gives, px (width, height); `None` when it has no valid
/// header. Reads the header only.
pub fn jpeg_size(data: &[u8]) -> Option<(usize, usize)> {
    let options = DecoderOptions::default().set_max_width(1 << 14).set_max_height(1 << 14);
    let mut decoder = JpegDecoder::new_with_options(ZCursor::new(data), options);
    decoder.decode_headers().ok()?;
    decoder.info().map(|i| (usize::from(i.width), usize::from(i.height)))
}

/// Decodes one JPEG of `width` x `height` to RGB; a header claiming another size is
/// refused before anything is allocated for the pixels.
pub fn decode_jpeg(data: &[u8], width: usize, height: usize) -> Result<RgbImage, String> {
    let options =
        DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB).set_max_width(width).set_max_height(height);
    let mut decoder = JpegDecoder::new_with_options(ZCursor::new(data), options);
    decoder.decode_headers().map_err(|e| format!("JPEG header: {e:?}"))?;
    let info = decoder.info().ok_or("JPEG header: no image size")?;
    if (usize::from(info.width), usize::from(info.height)) != (width, height) {
        return Err(format!("a {}x{} JPEG where the rig says {width}x{height}", info.width, info.height));
    }
    let rgb = decoder.decode().map_err(|e| format!("JPEG data: {e:?}"))?;
    if rgb.len() != width * height * 3 {
        return Err(format!("JPEG decoded to {} bytes, expected {}", rgb.len(), width * height * 3));
    }
    Ok(RgbImage { width, height, rgb })
}

/// `image` scaled to fit `size` x `size` keeping its aspect ratio, centred on black.
pub fn resize_with_pad(image: &RgbImage, size: usize, resizer: &mut Resizer) -> Result<RgbImage, String> {
    if size == 0 || size > crate::rig::MAX_SIDE {
        return Err(format!("resize to {size} px: expected 1..={}", crate::rig::MAX_SIDE));
    }
    if (image.width, image.height) == (size, size) {
        return Ok(image.clone());
    }
    let scale = size as f64 / image.width.max(image.height) as f64;
    let (w, h) = (
        ((image.width as f64 * scale).round() as usize).clamp(1, size),
        ((image.height as f64 * scale).round() as usize).clamp(1, size),
    );
    let src = ImageRef::new(image.width as u32, image.height as u32, &image.rgb, PixelType::U8x3)
        .map_err(|e| format!("{}x{} image: {e}", image.width, image.height))?;
    let mut dst = Image::new(w as u32, h as u32, PixelType::U8x3);
    let options = ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::Bilinear));
    resizer.resize(&src, &mut dst, &options).map_err(|e| format!("resize: {e}"))?;
    let scaled = dst.into_vec();
    let mut rgb = vec![0u8; size * size * 3];
    let (x0, y0) = ((size - w) / 2, (size - h) / 2);
    for (y, row) in scaled.chunks_exact(w * 3).enumerate() {
        let at = ((y0 + y) * size + x0) * 3;
        rgb[at..at + w * 3].copy_from_slice(row);
    }
    Ok(RgbImage { width: size, height: size, rgb })
}
