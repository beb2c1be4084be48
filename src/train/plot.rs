//! Loss curves by epoch on a log scale, like the paper's Figures 3 and 4.

use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::prelude::*;

/// One named curve: (epoch, loss) points.
pub struct Curve<'a> {
    pub name: &'a str,
    pub points: Vec<(f64, f64)>,
    pub dashed: bool,
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, title: &str, curves: &[Curve]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing the plot: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let all: Vec<(f64, f64)> = curves.iter().flat_map(|c| c.points.iter().copied()).filter(|p| p.1 > 0.0 && p.1.is_finite()).collect();
    if all.is_empty() {
        return Err(anyhow!("no positive losses to plot"));
    }
    let xmax = all.iter().map(|p| p.0).fold(1.0, f64::max);
    let ymin = all.iter().map(|p| p.1).fold(f64::MAX, f64::min) * 0.8;
    let ymax = all.iter().map(|p| p.1).fold(f64::MIN, f64::max) * 1.25;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..xmax.max(2.0), (ymin..ymax).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("epoch")
        .y_desc("MSE (log scale)")
        .y_label_formatter(&|v| format!("{v:.1e}"))
        .draw()
        .map_err(err)?;
    for (i, c) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let pts: Vec<(f64, f64)> = c.points.iter().copied().filter(|p| p.1 > 0.0 && p.1.is_finite()).collect();
        let style = ShapeStyle::from(color).stroke_width(2);
        if c.dashed {
            chart.draw_series(DashedLineSeries::new(pts, 6, 4, style)).map_err(err)?.label(c.name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color)
            });
        } else {
            chart.draw_series(LineSeries::new(pts, style)).map_err(err)?.label(c.name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color)
            });
        }
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Writes `stem.png` and `stem.svg` (through temporary names, renamed into place).
pub fn loss_plot(stem: &Path, title: &str, curves: &[Curve]) -> Result<()> {
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let tmp_png = stem.with_extension("tmp.png");
    let tmp_svg = stem.with_extension("tmp.svg");
    draw(BitMapBackend::new(&tmp_png, (900, 560)).into_drawing_area(), title, curves)?;
    draw(SVGBackend::new(&tmp_svg, (900, 560)).into_drawing_area(), title, curves)?;
    std::fs::rename(&tmp_png, &png)?;
    std::fs::rename(&tmp_svg, &svg)?;
    Ok(())
}
