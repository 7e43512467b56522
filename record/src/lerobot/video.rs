//! MP4 video of camera streams through the `ffmpeg` program, as LeRobot stores them:
//! AV1 (`libsvtav1`) in yuv420p with a keyframe every 2 frames, or H.264 (`libx264`)
//! where this ffmpeg lacks SVT-AV1. The writer pipes raw RGB frames into one ffmpeg
//! process per camera, which encodes beside the writer; the reader pipes frames out.
//! Without ffmpeg on the PATH, datasets use `dtype: image` (PNG in parquet) instead.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

use crate::error::{RecordError, Result};

/// An encoder this ffmpeg has: (ffmpeg encoder name, codec name for info.json).
pub fn available_encoder() -> Option<(&'static str, &'static str)> {
    encoder_for(64, 64)
}

/// The encoder for frames of `width` x `height`: SVT-AV1 where it accepts the size
/// (older SVT-AV1 needs at least 64 px per side), else H.264.
pub fn encoder_for(width: usize, height: usize) -> Option<(&'static str, &'static str)> {
    let out = Command::new("ffmpeg").args(["-hide_banner", "-encoders"]).output().ok()?;
    let list = String::from_utf8_lossy(&out.stdout);
    let candidates: &[(&str, &str)] =
        if width >= 64 && height >= 64 { &[("libsvtav1", "av1"), ("libx264", "h264")] } else { &[("libx264", "h264")] };
    candidates.iter().copied().find(|(enc, _)| list.contains(enc))
}

/// One camera's video being written.
pub(crate) struct VideoWriter {
    child: Child,
    stdin: Option<ChildStdin>,
    pub tmp: PathBuf,
    pub path: PathBuf,
    frame_bytes: usize,
}

impl VideoWriter {
    /// Starts ffmpeg writing `path` (under a temporary name) from `width` x `height` RGB frames.
    pub fn start(path: &Path, width: usize, height: usize, fps: u32, encoder: &str) -> Result<VideoWriter> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| RecordError::io(dir, e))?;
        }
        let tmp = path.with_extension("mp4.tmp");
        let size = format!("{width}x{height}");
        let rate = fps.to_string();
        let mut cmd = Command::new("ffmpeg");
        cmd.args(["-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s"]).args([
            size.as_str(),
            "-r",
            rate.as_str(),
            "-i",
            "-",
            "-c:v",
            encoder,
            "-pix_fmt",
            "yuv420p",
            "-g",
            "2",
        ]);
        match encoder {
            "libsvtav1" => cmd.args(["-crf", "30", "-preset", "10"]),
            _ => cmd.args(["-crf", "23", "-preset", "veryfast"]),
        };
        cmd.args(["-f", "mp4"]).arg(&tmp).stdin(Stdio::piped()).stdout(Stdio::null()).stderr(Stdio::piped());
        let mut child = cmd.spawn().map_err(|e| RecordError::io("ffmpeg", e))?;
        let stdin = child.stdin.take();
        Ok(VideoWriter { child, stdin, tmp, path: path.into(), frame_bytes: width * height * 3 })
    }

    /// Hands one RGB frame to the encoder (blocks while ffmpeg's pipe is full).
    pub fn push(&mut self, rgb: &[u8]) -> Result<()> {
        if rgb.len() != self.frame_bytes {
            return Err(RecordError::BadEpisode(format!(
                "video frame of {} bytes, {} expected",
                rgb.len(),
                self.frame_bytes
            )));
        }
        let stdin = self.stdin.as_mut().ok_or_else(|| RecordError::BadEpisode("video already finished".into()))?;
        if let Err(e) = stdin.write_all(rgb) {
            // ffmpeg stopped: its own words say why.
            return Err(match self.finish() {
                Err(why) => why,
                Ok(()) => RecordError::io(&self.tmp, e),
            });
        }
        Ok(())
    }

    /// Closes the stream and waits for ffmpeg; the file is complete (not yet synced).
    pub fn finish(&mut self) -> Result<()> {
        drop(self.stdin.take());
        let mut err = String::new();
        if let Some(mut s) = self.child.stderr.take() {
            let _ = s.read_to_string(&mut err);
        }
        let status = self.child.wait().map_err(|e| RecordError::io(&self.tmp, e))?;
        if !status.success() {
            return Err(RecordError::invalid(&self.tmp, format!("ffmpeg failed ({status}): {}", err.trim())));
        }
        Ok(())
    }
}

impl Drop for VideoWriter {
    fn drop(&mut self) {
        // Unfinished: stop ffmpeg and leave nothing behind. Finished: the file is the
        // commit thread's (it renames it), and wait() just reaps.
        if self.stdin.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Every frame of a video, as RGB bytes of `width` x `height`.
pub fn decode(path: &Path, width: usize, height: usize) -> Result<Vec<Vec<u8>>> {
    if !path.exists() {
        return Err(RecordError::invalid(path, "video file missing"));
    }
    let out = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-i"])
        .arg(path)
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .output()
        .map_err(|e| RecordError::invalid(path, format!("decoding needs ffmpeg on the PATH: {e}")))?;
    if !out.status.success() {
        return Err(RecordError::invalid(path, format!("ffmpeg: {}", String::from_utf8_lossy(&out.stderr).trim())));
    }
    let n = width * height * 3;
    if n == 0 || out.stdout.len() % n != 0 {
        return Err(RecordError::invalid(path, format!("video frames are not {width}x{height}")));
    }
    Ok(out.stdout.chunks_exact(n).map(<[u8]>::to_vec).collect())
}

/// Frames in a video (packets of its first video stream), by ffprobe.
pub fn frame_count(path: &Path) -> Result<u64> {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-count_packets", "-show_entries", "stream=nb_read_packets"])
        .args(["-of", "csv=p=0"])
        .arg(path)
        .output()
        .map_err(|e| RecordError::invalid(path, format!("checking videos needs ffprobe on the PATH: {e}")))?;
    let text = String::from_utf8_lossy(&out.stdout);
    text.trim().parse().map_err(|_| {
        RecordError::invalid(path, format!("not a readable video: {}", String::from_utf8_lossy(&out.stderr).trim()))
    })
}
