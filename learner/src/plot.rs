//! The loss curve of a checkpoint (`loss.png`), drawn with plotters into an RGB
//! buffer and written as a PNG (`batch::plot`).

use std::path::Path;

use anyhow::Result;
use batch::plot::{register_font, write_png};
use plotters::prelude::*;

use super::checkpoint::EpochRecord;

/// Plot width and height, px.
const SIZE: (u32, u32) = (720, 420);

/// Training loss per epoch (log scale) to `path`.
pub fn loss_curve(history: &[EpochRecord], path: &Path) -> Result<()> {
    register_font();
    let mut rgb = vec![255u8; (SIZE.0 * SIZE.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, SIZE).into_drawing_area();
        let points: Vec<(f64, f64)> =
            history.iter().filter(|r| r.loss > 0.0).map(|r| (f64::from(r.epoch), r.loss)).collect();
        let max_epoch = points.last().map_or(1.0, |p| p.0.max(1.0));
        let lo = points.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        let hi = points.iter().map(|p| p.1).fold(0.0, f64::max);
        let (lo, hi) = if points.is_empty() { (0.01, 1.0) } else { (lo * 0.8, hi * 1.25) };
        let mut chart = ChartBuilder::on(&root)
            .caption("built-in policy: training loss (L1, normalized actions)", ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.5f64..max_epoch + 0.5, (lo..hi).log_scale())
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        chart
            .configure_mesh()
            .x_desc("epoch")
            .y_desc("loss")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        chart
            .draw_series(LineSeries::new(points.iter().copied(), BLUE.stroke_width(2)))
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        chart
            .draw_series(points.iter().map(|p| Circle::new(*p, 3, BLUE.filled())))
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        root.present().map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    }
    write_png(path, &rgb, SIZE)
}
