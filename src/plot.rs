//! The charts drive draws: loss curves by epoch on a log scale, like the
//! paper's Figures 3 and 4 (`drive train`, `drive eval`), and predicted
//! against recorded commands over a run, like Donkeycar's tubplot
//! (`drive eval --checkpoint --plot`). Files are drawn under temporary
//! names and renamed into place.

use std::path::Path;

use anyhow::{Context, Result, anyhow};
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
    // Ticks of our own: plotters labels a log axis only from the first power
    // of ten inside it, so a curve from 6e-3 down to 1.4e-3 had no label.
    let ticks = log_ticks(ymin, ymax);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..xmax.max(2.0), (ymin..ymax).log_scale().with_key_points(ticks))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("epoch")
        .x_label_formatter(&|v| epoch_label(*v))
        .y_desc("MSE (log scale)")
        .y_label_formatter(&|v| format!("{v:.0e}"))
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
            // A one-epoch run's curve is a single point, which a line never draws.
            if let [p] = pts[..] {
                chart.draw_series(std::iter::once(Circle::new(p, 4, color.filled()))).map_err(err)?;
            }
            chart.draw_series(LineSeries::new(pts, style)).map_err(err)?.label(c.name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color)
            });
        }
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// An epoch tick as the number people count: plotters' default wrote the
/// whole epochs of a 30-epoch run as 5.0, 10.0, ...
fn epoch_label(v: f64) -> String {
    if (v - v.round()).abs() < 1e-9 { format!("{}", v.round() as i64) } else { format!("{v:.1}") }
}

/// 1, 2 and 5 times the powers of ten within `lo..hi` (1 to 9 times where
/// the range spans less than a decade, so that at least a few are labelled).
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let pick = |ms: &[f64]| -> Vec<f64> {
        let mut out = Vec::new();
        let mut p = 10f64.powf(lo.log10().floor());
        while p <= hi {
            out.extend(ms.iter().map(|m| m * p).filter(|v| *v >= lo && *v <= hi));
            p *= 10.0;
        }
        out
    };
    let coarse = pick(&[1.0, 2.0, 5.0]);
    if coarse.len() >= 4 { coarse } else { pick(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]) }
}

/// Writes `stem.png` and `stem.svg` (through temporary names, renamed into place).
pub fn loss_plot(stem: &Path, title: &str, curves: &[Curve]) -> Result<()> {
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let tmp_png = stem.with_extension("tmp.png");
    let tmp_svg = stem.with_extension("tmp.svg");
    draw(BitMapBackend::new(&tmp_png, (900, 560)).into_drawing_area(), title, curves).with_context(|| format!("writing {}", png.display()))?;
    draw(SVGBackend::new(&tmp_svg, (900, 560)).into_drawing_area(), title, curves).with_context(|| format!("writing {}", svg.display()))?;
    rename(&tmp_png, &png)?;
    rename(&tmp_svg, &svg)
}

fn rename(from: &Path, to: &Path) -> Result<()> {
    std::fs::rename(from, to).with_context(|| format!("renaming {} to {}", from.display(), to.display()))
}

/// Recorded and predicted steering (top) and motor (bottom) over time:
/// `pts` holds (seconds, [steering recorded, predicted, motor recorded, predicted]).
pub fn tubplot(png: &Path, name: &str, titles: &[String; 2], pts: &[(f64, [f64; 4])]) -> Result<()> {
    let tmp = png.with_extension("tmp.png");
    draw_tubplot(BitMapBackend::new(&tmp, (1100, 640)).into_drawing_area(), name, titles, pts).with_context(|| format!("writing {}", png.display()))?;
    rename(&tmp, png)
}

fn draw_tubplot<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, name: &str, titles: &[String; 2], pts: &[(f64, [f64; 4])]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing the plot: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let tmax = pts.last().map_or(1.0, |p| p.0).max(1.0);
    // Break the lines where the run leaves a segment (gaps between windows).
    let pieces = |k: usize| -> Vec<Vec<(f64, f64)>> {
        let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
        let mut last = f64::NEG_INFINITY;
        for (t, v) in pts {
            if *t - last > 0.5 {
                out.push(Vec::new());
            }
            out.last_mut().expect("pushed").push((*t, v[k]));
            last = *t;
        }
        out
    };
    let areas = root.split_evenly((2, 1));
    for (a, (title, rec, pred)) in areas.iter().zip([(&titles[0], 0, 1), (&titles[1], 2, 3)]) {
        let lo = pts.iter().map(|p| p.1[rec].min(p.1[pred])).fold(f64::MAX, f64::min);
        let hi = pts.iter().map(|p| p.1[rec].max(p.1[pred])).fold(f64::MIN, f64::max);
        let pad = ((hi - lo) * 0.05).max(1e-6);
        let (lo, hi) = (lo - pad, hi + pad);
        let mut chart = ChartBuilder::on(a)
            .caption(format!("{name}: {title}"), ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(48)
            .build_cartesian_2d(0.0..tmax, lo..hi)
            .map_err(err)?;
        chart.configure_mesh().x_desc("time (s)").draw().map_err(err)?;
        for (i, p) in pieces(rec).into_iter().enumerate() {
            let s = chart.draw_series(LineSeries::new(p, BLACK.stroke_width(2))).map_err(err)?;
            if i == 0 {
                s.label("recorded").legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK));
            }
        }
        for (i, p) in pieces(pred).into_iter().enumerate() {
            let s = chart.draw_series(LineSeries::new(p, RED.stroke_width(2))).map_err(err)?;
            if i == 0 {
                s.label("predicted (step 0)").legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], RED));
            }
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}


/// Curves on linear axes with their points marked (`drive dagger`'s
/// autonomy by round): `y_range` fixed so that rounds compare by eye.
pub fn line_plot(png: &Path, title: &str, (x_desc, y_desc): (&str, &str), y_range: (f64, f64), curves: &[Curve]) -> Result<()> {
    let tmp = png.with_extension("tmp.png");
    draw_lines(BitMapBackend::new(&tmp, (900, 560)).into_drawing_area(), title, (x_desc, y_desc), y_range, curves).with_context(|| format!("writing {}", png.display()))?;
    rename(&tmp, png)
}

fn draw_lines<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, title: &str, (x_desc, y_desc): (&str, &str), (lo, hi): (f64, f64), curves: &[Curve]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing the plot: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let xs = curves.iter().flat_map(|c| c.points.iter().map(|p| p.0));
    let xmax = xs.fold(1.0, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(-0.2..xmax + 0.2, lo..hi)
        .map_err(err)?;
    chart.configure_mesh().x_desc(x_desc).y_desc(y_desc).x_labels(xmax as usize + 2).draw().map_err(err)?;
    for (i, c) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let style = ShapeStyle::from(color).stroke_width(2);
        chart
            .draw_series(LineSeries::new(c.points.clone(), style))
            .map_err(err)?
            .label(c.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color));
        chart.draw_series(c.points.iter().map(|&p| Circle::new(p, 4, color.filled()))).map_err(err)?;
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_one_epoch_runs_losses_show_as_points() {
        let (w, h) = (900usize, 560usize);
        let mut buf = vec![0u8; w * h * 3];
        let curves = [
            Curve { name: "validation", points: vec![(1.0, 2.3e-3)], dashed: false },
            Curve { name: "training", points: vec![(1.0, 5.7e-3)], dashed: false },
        ];
        draw(BitMapBackend::with_buffer(&mut buf, (w as u32, h as u32)).into_drawing_area(), "t", &curves).unwrap();
        // Pixels of each curve's colour left of the legend (which sits at the right edge).
        for (i, c) in curves.iter().enumerate() {
            let RGBAColor(r, g, b, _) = Palette99::pick(i).to_rgba();
            let n = (0..h).flat_map(|y| (0..w * 6 / 10).map(move |x| (y * w + x) * 3)).filter(|&o| buf[o..o + 3] == [r, g, b]).count();
            assert!(n >= 20, "{}: {n} pixels of its colour in the plot area", c.name);
        }
    }

    #[test]
    fn whole_epochs_are_labelled_without_a_decimal() {
        assert_eq!(super::epoch_label(5.0), "5");
        assert_eq!(super::epoch_label(150.0), "150");
        assert_eq!(super::epoch_label(0.0), "0");
        assert_eq!(super::epoch_label(2.5), "2.5");
    }

    #[test]
    fn log_ticks_label_every_decade_the_curve_spans() {
        // The validation curve of docs/train.md's F-RFCN: 6e-3 down to 1.4e-3.
        let t = super::log_ticks(1.1e-3, 7.5e-3);
        assert_eq!(t.len(), 6, "{t:?}");
        assert!((t[0] - 2e-3).abs() < 1e-15 && (t[5] - 7e-3).abs() < 1e-15, "{t:?}");
        let wide = super::log_ticks(4e-4, 3e-2);
        assert_eq!(wide.len(), 6, "{wide:?}");
        assert!((wide[0] - 5e-4).abs() < 1e-15 && (wide[5] - 2e-2).abs() < 1e-15, "{wide:?}");
    }
}
