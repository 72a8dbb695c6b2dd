//! The demo's plot (plotters, with the DejaVu Sans font shipped in experiments/assets). Left: each
//! robot's x-y error per scan over both missions on a log scale, a grey line marking the model
//! roll-out between them. Right: each robot's network mIoU inside the LiDAR's field of view,
//! mission 1 (pretrained, light) beside mission 2 (self-improved, dark).

use anyhow::{Context, Result, anyhow};
use image::RgbImage;
use planloc_edge::mission::MissionReport;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;
use std::sync::OnceLock;

const WIDTH: u32 = 1200;
const HEIGHT: u32 = 480;
/// The left panel's width; the right panel has the rest.
const LEFT_WIDTH: u32 = 780;
const MARGIN: u32 = 12;
/// Below each chart: a strip for its legend.
const LEGEND_HEIGHT: u32 = 56;
const X_LABEL_AREA: u32 = 46;
const Y_LABEL_AREA: u32 = 70;
const FAMILY: &str = "sans-serif";
/// Every text is drawn with this font, registered with plotters once: nothing reads the
/// system's fonts.
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const COLOURS: [RGBColor; 4] =
    [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(148, 103, 189)];
const ROLL_OUT: RGBColor = RGBColor(150, 150, 150);
const GRID: RGBColor = RGBColor(225, 225, 225);
const FAINT_GRID: RGBColor = RGBColor(242, 242, 242);
/// Errors below this are drawn at it (the log axis has to start somewhere).
const FLOOR_MM: f64 = 1.0;

fn colour(robot: usize) -> RGBColor {
    COLOURS[robot % COLOURS.len()]
}

/// The colour mixed two thirds with white: mission 1's bars.
fn light(c: RGBColor) -> RGBColor {
    let mix = |v: u8| ((v as u32 + 2 * 255) / 3) as u8;
    RGBColor(mix(c.0), mix(c.1), mix(c.2))
}

fn register_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(anyhow!("the embedded plot font is not a valid TrueType font")) }
}

fn drawing<T, E: std::error::Error + Send + Sync + 'static>(result: Result<T, E>) -> Result<T> {
    result.context("drawing the plot")
}

/// What a legend entry shows before its text.
enum Key {
    Line(RGBColor),
    /// One square per colour.
    Squares(Vec<RGBColor>),
}

/// Lays the entries out left to right in `area`, wrapping onto a second row where needed.
fn legend(area: &DrawingArea<BitMapBackend<'_>, Shift>, entries: &[(Key, String)]) -> Result<()> {
    let font = TextStyle::from((FAMILY, 15).into_font());
    let (width, _) = area.dim_in_pixel();
    let left = (MARGIN + Y_LABEL_AREA) as i32;
    let (mut x, mut y) = (left, 6);
    for (key, text) in entries {
        let key_width = match key {
            Key::Line(_) => 24,
            Key::Squares(colours) => 14 * colours.len() as i32,
        };
        let (text_width, _) = drawing(area.estimate_text_size(text, &font))?;
        let entry_width = key_width + 6 + text_width as i32;
        if x > left && x + entry_width > width as i32 - MARGIN as i32 {
            (x, y) = (left, y + 24);
        }
        match key {
            Key::Line(c) => {
                drawing(area.draw(&PathElement::new(vec![(x, y + 9), (x + key_width, y + 9)], c.stroke_width(3))))?
            }
            Key::Squares(colours) => {
                for (i, c) in colours.iter().enumerate() {
                    let x0 = x + 14 * i as i32;
                    drawing(area.draw(&Rectangle::new([(x0, y + 2), (x0 + 12, y + 16)], c.filled())))?;
                }
            }
        }
        drawing(area.draw(&Text::new(text.clone(), (x + key_width + 6, y), font.clone())))?;
        x += entry_width + 28;
    }
    Ok(())
}

/// The log axis' range: from the decade below the values to a little above the highest.
fn log_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (low, high) =
        values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !high.is_finite() {
        return (FLOOR_MM, 1000.0);
    }
    let low = 10f64.powf(low.max(FLOOR_MM).log10().floor());
    let high = (high * 1.3).max(low * 10.0);
    (low, high)
}

/// Tick labels at 1, 2 and 5 of every decade, grid lines at each of 1 to 9.
fn log_ticks(low: f64, high: f64) -> (Vec<f64>, Vec<f64>) {
    let (mut bold, mut faint) = (Vec::new(), Vec::new());
    let mut decade = low;
    while decade <= high * 1.001 {
        for step in 1..10 {
            let v = decade * step as f64;
            if v > high * 1.001 {
                break;
            }
            if matches!(step, 1 | 2 | 5) { bold.push(v) } else { faint.push(v) }
        }
        decade *= 10.0;
    }
    (bold, faint)
}

fn error_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    labels: &[String],
    first: &[MissionReport],
    second: &[MissionReport],
) -> Result<()> {
    let (chart_area, legend_area) = area.split_vertically(HEIGHT - LEGEND_HEIGHT);
    let series: Vec<Vec<f64>> = first
        .iter()
        .zip(second)
        .map(|(a, b)| a.xy_errors_mm.iter().chain(&b.xy_errors_mm).copied().collect())
        .collect();
    let longest = series.iter().map(Vec::len).max().unwrap_or(0).max(2);
    let (low, high) = log_range(series.iter().flatten().copied());
    let (bold, faint) = log_ticks(low, high);
    let mut chart = drawing(
        ChartBuilder::on(&chart_area)
            .caption("x-y error per scan", (FAMILY, 22))
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(
                0f64..(longest - 1) as f64,
                (low..high).log_scale().with_key_points(bold).with_light_points(faint),
            ),
    )?;
    drawing(
        chart
            .configure_mesh()
            .x_desc("scan (mission 1, then mission 2)")
            .y_desc("x-y error [mm], log scale")
            .x_labels(12)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v}"))
            .label_style((FAMILY, 14))
            .axis_desc_style((FAMILY, 15))
            .bold_line_style(GRID)
            .light_line_style(FAINT_GRID)
            .draw(),
    )?;

    // The roll-out: where each robot's first mission ends (the same scan, unless one skipped).
    let mut splits: Vec<usize> = first.iter().zip(second).map(|(a, _)| a.xy_errors_mm.len()).collect();
    splits.sort_unstable();
    splits.dedup();
    for &split in &splits {
        let x = split as f64 - 0.5;
        drawing(chart.draw_series(LineSeries::new(vec![(x, low), (x, high)], ROLL_OUT.stroke_width(2))))?;
    }
    for (r, values) in series.iter().enumerate() {
        let points =
            values.iter().enumerate().filter(|(_, v)| !v.is_nan()).map(|(i, v)| (i as f64, v.clamp(low, high)));
        drawing(chart.draw_series(LineSeries::new(points, colour(r).stroke_width(2))))?;
    }

    let mut entries: Vec<(Key, String)> =
        (0..series.len()).map(|r| (Key::Line(colour(r)), robot_label(labels, r))).collect();
    if !splits.is_empty() {
        entries.push((Key::Line(ROLL_OUT), "model roll-out (mission 1 | mission 2)".into()));
    }
    legend(&legend_area, &entries)
}

fn robot_label(labels: &[String], robot: usize) -> String {
    labels.get(robot).cloned().unwrap_or_else(|| format!("robot {}", robot + 1))
}

fn miou_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    labels: &[String],
    first: &[MissionReport],
    second: &[MissionReport],
) -> Result<()> {
    let (chart_area, legend_area) = area.split_vertically(HEIGHT - LEGEND_HEIGHT);
    let robots = first.len().min(second.len());
    let slots = robots.max(1);
    let names: Vec<String> = (0..robots).map(|r| robot_label(labels, r)).collect();
    // Ten units a robot on the x axis: its bars at 1..5 and 5..9, its name at 5.
    let centres: Vec<i32> = (0..slots as i32).map(|r| 10 * r + 5).collect();
    let mut chart = drawing(
        ChartBuilder::on(&chart_area)
            .caption("mIoU inside the LiDAR field of view", (FAMILY, 22))
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA - 14)
            .build_cartesian_2d((0..10 * slots as i32).with_key_points(centres), 0f64..1f64),
    )?;
    let name_of = |v: &i32| names.get((v / 10).max(0) as usize).cloned().unwrap_or_default();
    drawing(
        chart
            .configure_mesh()
            .disable_x_mesh()
            .y_desc("mIoU")
            .x_desc("robot (building)")
            .y_labels(6)
            .x_label_formatter(&name_of)
            .y_label_formatter(&|v| format!("{v:.1}"))
            .label_style((FAMILY, 14))
            .axis_desc_style((FAMILY, 15))
            .bold_line_style(GRID)
            .light_line_style(FAINT_GRID)
            .draw(),
    )?;
    let value_font = TextStyle::from((FAMILY, 13).into_font()).pos(plotters::style::text_anchor::Pos::new(
        plotters::style::text_anchor::HPos::Center,
        plotters::style::text_anchor::VPos::Bottom,
    ));
    for (r, (a, b)) in first.iter().zip(second).enumerate() {
        for (k, (miou, shade)) in [(a.miou_fov, light(colour(r))), (b.miou_fov, colour(r))].into_iter().enumerate() {
            let x0 = 10 * r as i32 + 1 + 4 * k as i32;
            let (x1, centre) = (x0 + 4, x0 + 2);
            let Some(miou) = miou.filter(|m| m.is_finite()) else {
                drawing(chart.draw_series(std::iter::once(Text::new("n/a", (centre, 0.02), value_font.clone()))))?;
                continue;
            };
            let miou = miou.clamp(0.0, 1.0);
            drawing(chart.draw_series(std::iter::once(Rectangle::new([(x0, 0.0), (x1, miou)], shade.filled()))))?;
            let text = Text::new(format!("{miou:.2}"), (centre, miou), value_font.clone());
            drawing(chart.draw_series(std::iter::once(text)))?;
        }
    }
    let (lights, darks) = (0..robots).map(|r| (light(colour(r)), colour(r))).unzip();
    legend(
        &legend_area,
        &[
            (Key::Squares(lights), "mission 1 (pretrained)".into()),
            (Key::Squares(darks), "mission 2 (self-improved)".into()),
        ],
    )
}

/// Draws the plot of both missions; `labels` names the robots in order (e.g.
/// "robot-1 (garage)"; "robot N" where one is missing).
pub fn write_plot(path: &Path, labels: &[String], first: &[MissionReport], second: &[MissionReport]) -> Result<()> {
    register_font()?;
    let mut buffer = vec![255u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (WIDTH, HEIGHT)).into_drawing_area();
        let (left, right) = root.split_horizontally(LEFT_WIDTH);
        error_panel(&left, labels, first, second)?;
        miou_panel(&right, labels, first, second)?;
        drawing(root.present())?;
    }
    let image = RgbImage::from_raw(WIDTH, HEIGHT, buffer).context("the plot's buffer has the wrong size")?;
    image.save(path).with_context(|| format!("writing the plot {}", path.display()))
}

/// A bar chart of groups (e.g. buildings) with one bar per series (e.g. method): each bar
/// the mean over its values (seeds), a whisker of one standard deviation and the values as
/// dots. A group without values shows "n/a".
pub fn write_bars(
    path: &Path,
    title: &str,
    (x_desc, y_desc): (&str, &str),
    groups: &[String],
    series: &[(String, Vec<Vec<f64>>)],
) -> Result<()> {
    const BARS_WIDTH: u32 = 900;
    register_font()?;
    let mut buffer = vec![255u8; (BARS_WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (BARS_WIDTH, HEIGHT)).into_drawing_area();
        let (chart_area, legend_area) = root.split_vertically(HEIGHT - LEGEND_HEIGHT);
        let finite = |v: &&f64| v.is_finite();
        let highest = series.iter().flat_map(|(_, g)| g.iter().flatten()).filter(finite).fold(0f64, |m, v| m.max(*v));
        let top = if highest > 0.0 { highest * 1.15 } else { 1.0 };
        // Ten units a group: its bars share 1..9, its name at 5.
        let slots = groups.len().max(1) as i32;
        let centres: Vec<i32> = (0..slots).map(|g| 10 * g + 5).collect();
        let mut chart = drawing(
            ChartBuilder::on(&chart_area)
                .caption(title, (FAMILY, 22))
                .margin(MARGIN)
                .x_label_area_size(X_LABEL_AREA)
                .y_label_area_size(Y_LABEL_AREA)
                .build_cartesian_2d((0..10 * slots).with_key_points(centres), 0f64..top),
        )?;
        let name_of = |v: &i32| groups.get((v / 10).max(0) as usize).cloned().unwrap_or_default();
        drawing(
            chart
                .configure_mesh()
                .disable_x_mesh()
                .y_desc(y_desc)
                .x_desc(x_desc)
                .y_labels(6)
                .x_label_formatter(&name_of)
                .label_style((FAMILY, 14))
                .axis_desc_style((FAMILY, 15))
                .bold_line_style(GRID)
                .light_line_style(FAINT_GRID)
                .draw(),
        )?;
        let n = series.len().max(1) as i32;
        let width = (8 / n).max(1);
        let small = TextStyle::from((FAMILY, 12).into_font());
        for (k, (_, per_group)) in series.iter().enumerate() {
            for (g, values) in per_group.iter().enumerate() {
                let values: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
                let x0 = 10 * g as i32 + 1 + width * k as i32;
                let (x1, centre) = (x0 + width, x0 + width / 2);
                let Some((mean, std)) = crate::mean_and_std(&values) else {
                    drawing(chart.draw_series(std::iter::once(Text::new("n/a", (x0, top * 0.02), small.clone()))))?;
                    continue;
                };
                let c = colour(k);
                drawing(
                    chart.draw_series(std::iter::once(Rectangle::new([(x0, 0.0), (x1, mean)], light(c).filled()))),
                )?;
                let whisker = vec![(centre, (mean - std).max(0.0)), (centre, (mean + std).min(top))];
                drawing(chart.draw_series(std::iter::once(PathElement::new(whisker, BLACK.stroke_width(2)))))?;
                drawing(chart.draw_series(values.iter().map(|v| Circle::new((centre, *v), 3, c.filled()))))?;
            }
        }
        let entries: Vec<(Key, String)> =
            series.iter().enumerate().map(|(k, (name, _))| (Key::Squares(vec![colour(k)]), name.clone())).collect();
        let mut entries = entries;
        entries.push((Key::Line(BLACK), "bar: mean over seeds, line: ± 1 std, dots: each seed".into()));
        legend(&legend_area, &entries)?;
        drawing(root.present())?;
    }
    let image = RgbImage::from_raw(BARS_WIDTH, HEIGHT, buffer).context("the plot's buffer has the wrong size")?;
    image.save(path).with_context(|| format!("writing the plot {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(xy_errors_mm: Vec<f64>, miou_fov: Option<f64>) -> MissionReport {
        MissionReport { scans: xy_errors_mm.len(), xy_errors_mm, miou_fov, ..MissionReport::default() }
    }

    /// Near-black pixels (text, axes, ticks) in the rectangle `x` by `y`.
    fn ink(image: &RgbImage, x: std::ops::Range<u32>, y: std::ops::Range<u32>) -> usize {
        y.flat_map(|y| x.clone().map(move |x| (x, y)))
            .filter(|&(x, y)| image.get_pixel(x, y).0.iter().all(|&c| c < 100))
            .count()
    }

    #[test]
    fn the_plot_has_titles_axes_and_legends() {
        let wave = |n: usize, base: f64| (0..n).map(|i| base + 10.0 * (i as f64 * 0.3).sin()).collect::<Vec<_>>();
        let mut spiky = wave(40, 60.0);
        spiky[20..30].fill(25_000.0); // a long loss: the log axis keeps the rest readable
        let first = [report(wave(40, 40.0), Some(0.55)), report(spiky, Some(0.48))];
        let second = [report(wave(35, 20.0), Some(0.81)), report(wave(35, 30.0), None)];
        let labels = ["robot-1 (garage)".to_string(), "robot-2 (office)".to_string()];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plot.png");
        write_plot(&path, &labels, &first, &second).unwrap();
        let image = image::open(&path).unwrap().to_rgb8();
        assert_eq!(image.dimensions(), (WIDTH, HEIGHT));

        // The left chart's plotting area starts right of its y labels and ends above its x labels.
        let plot_left = MARGIN + Y_LABEL_AREA;
        let plot_bottom = HEIGHT - LEGEND_HEIGHT - MARGIN - X_LABEL_AREA;
        let y_labels = ink(&image, 0..plot_left - 4, HEIGHT / 4..plot_bottom - 10);
        let x_labels = ink(&image, plot_left + 10..LEFT_WIDTH - MARGIN, plot_bottom + 4..HEIGHT - LEGEND_HEIGHT);
        let titles = (ink(&image, 0..LEFT_WIDTH, 0..36), ink(&image, LEFT_WIDTH..WIDTH, 0..36));
        let legend = ink(&image, 0..WIDTH, HEIGHT - LEGEND_HEIGHT..HEIGHT);
        assert!(y_labels > 50, "y tick labels and unit: {y_labels} dark pixels");
        assert!(x_labels > 50, "x tick labels: {x_labels} dark pixels");
        assert!(titles.0 > 50 && titles.1 > 50, "panel titles: {titles:?} dark pixels");
        assert!(legend > 100, "legends: {legend} dark pixels");
        // The robots' colours are in it (lines and bars).
        for c in COLOURS.iter().take(2) {
            let count = image.pixels().filter(|p| p.0 == [c.0, c.1, c.2]).count();
            assert!(count > 100, "colour {c:?}: {count} pixels");
        }
    }
}
