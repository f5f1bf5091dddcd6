//! Rendering figures end to end into a temp folder.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

use std::path::Path;

use pliant_report::{render, Figure, ReportError, Series};

const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

fn loss_figure() -> Figure {
    let x: Vec<f64> = (0..200).map(f64::from).collect();
    let train: Vec<f64> = x.iter().map(|t| 2.0 * (-t / 30.0).exp() + 1e-4).collect();
    let mut val: Vec<f64> = x.iter().map(|t| 3.0 * (-t / 40.0).exp() + 5e-3 + 1e-3 * (t / 3.0).sin().abs()).collect();
    // Values a log axis must drop.
    val[50] = 0.0;
    val[51] = -1.0;
    val[120] = f64::NAN;
    Figure {
        title: "Training loss & validation".into(),
        x_label: "epoch".into(),
        y_label: "loss (MSE)".into(),
        log_y: true,
        series: vec![Series::new("train", x.clone(), train), Series::new("validation", x, val)],
    }
}

fn tracking_figure() -> Figure {
    let t: Vec<f64> = (0..400).map(|i| f64::from(i) * 0.01).collect();
    let target: Vec<f64> = t.iter().map(|t| 0.5 * (1.3 * t).sin()).collect();
    let mut actual: Vec<f64> = t.iter().map(|t| 0.5 * (1.3 * t - 0.2).sin() * (1.0 - (-2.0 * t).exp())).collect();
    actual[100] = f64::INFINITY;
    let error: Vec<f64> = target.iter().zip(&actual).map(|(a, b)| a - b).collect();
    Figure {
        title: "Tip position tracking".into(),
        x_label: "time [s]".into(),
        y_label: "bend angle [rad]".into(),
        log_y: false,
        series: vec![
            Series::new("target", t.clone(), target),
            Series::new("actual", t.clone(), actual),
            Series::new("error", t, error),
        ],
    }
}

fn check_outputs(dir: &Path, stem: &str, fig: &Figure) {
    let png = std::fs::read(dir.join(format!("{stem}.png"))).unwrap();
    assert!(png.starts_with(PNG_MAGIC), "not a PNG");
    // IHDR width: one paper column (3.5 in) at 300 dpi; a panel 150 pt tall plus its title and
    // legend rows.
    assert_eq!(&png[16..20], &1050u32.to_be_bytes());
    let height = u32::from_be_bytes(png[20..24].try_into().unwrap());
    assert!((625..=800).contains(&height), "{height} px");

    let svg = std::fs::read_to_string(dir.join(format!("{stem}.svg"))).unwrap();
    assert!(svg.starts_with("<svg width=\"252pt\" height=\""), "{}", &svg[..svg.len().min(200)]);
    let escaped_title = fig.title.replace('&', "&amp;");
    assert!(svg.contains(&escaped_title), "SVG lacks the title");
    assert!(svg.contains(&fig.x_label), "SVG lacks the x label");
    assert!(svg.contains(&fig.y_label), "SVG lacks the y label");
    for s in &fig.series {
        assert!(svg.contains(&format!(">{}<", s.label)) || svg.contains(&s.label));
    }
    // Only the two outputs, no temp files left behind.
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&format!(".{stem}")) || n.starts_with(stem))
        .collect();
    names.sort();
    assert_eq!(names, vec![format!("{stem}.png"), format!("{stem}.svg")]);
}

#[test]
fn renders_log_figure() {
    let tmp = tempfile::tempdir().unwrap();
    let fig = loss_figure();
    render(&fig, tmp.path(), "loss").unwrap();
    check_outputs(tmp.path(), "loss", &fig);
}

#[test]
fn renders_linear_figure_into_new_subfolder() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("plots");
    let fig = tracking_figure();
    render(&fig, &dir, "tracking").unwrap();
    check_outputs(&dir, "tracking", &fig);
}

#[test]
fn rerender_overwrites() {
    let tmp = tempfile::tempdir().unwrap();
    let mut fig = tracking_figure();
    render(&fig, tmp.path(), "p").unwrap();
    fig.title = "Second version".into();
    render(&fig, tmp.path(), "p").unwrap();
    check_outputs(tmp.path(), "p", &fig);
}

#[test]
fn edge_case_figures_render() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        // Single point, constant values, a narrow log range within one decade.
        (false, vec![1.0], vec![5.0]),
        (false, vec![0.0, 1.0, 2.0], vec![0.0, 0.0, 0.0]),
        (true, vec![0.0, 1.0, 2.0], vec![2.0, 3.0, 8.0]),
        (true, vec![0.0, 1.0], vec![7.0, 7.0]),
        (true, vec![0.0, 1.0, 2.0], vec![1e-12, 1e-3, 1e12]),
        (false, vec![-1e9, 1e9], vec![1e-9, 2e-9]),
    ];
    for (i, (log_y, x, y)) in cases.into_iter().enumerate() {
        let fig = Figure {
            title: format!("case {i}"),
            x_label: "x".into(),
            y_label: "y".into(),
            log_y,
            series: vec![Series::new(String::new(), x, y)],
        };
        render(&fig, tmp.path(), &format!("case{i}")).unwrap();
        check_outputs(tmp.path(), &format!("case{i}"), &fig);
    }
}

#[test]
fn log_plot_of_non_positive_values_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let fig = Figure {
        title: "bad log".into(),
        log_y: true,
        series: vec![Series {
            label: "s".into(),
            x: vec![0.0, 1.0, 2.0, 3.0],
            y: vec![0.0, -1.0, f64::NAN, f64::INFINITY],
            ..Series::default()
        }],
        ..Figure::default()
    };
    let err = render(&fig, tmp.path(), "bad").unwrap_err();
    assert!(matches!(&err, ReportError::NoPlottableData { figure, log_y: true } if figure == "bad log"), "{err}");
    assert!(err.to_string().contains("bad log"));
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}

#[test]
fn all_non_finite_linear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let fig = Figure {
        title: "nans".into(),
        series: vec![Series::new("s", vec![0.0, f64::NAN], vec![f64::NAN, 1.0])],
        ..Figure::default()
    };
    let err = render(&fig, tmp.path(), "nans").unwrap_err();
    assert!(matches!(err, ReportError::NoPlottableData { log_y: false, .. }));
}

#[test]
fn mismatched_lengths_and_no_series_error() {
    let tmp = tempfile::tempdir().unwrap();
    let mut fig = tracking_figure();
    fig.series[1].y.pop();
    let err = render(&fig, tmp.path(), "x").unwrap_err();
    assert!(
        matches!(&err, ReportError::SeriesLength { series, x_len: 400, y_len: 399, .. } if series == "actual"),
        "{err}"
    );
    let msg = err.to_string();
    assert!(msg.contains("actual") && msg.contains("Tip position tracking"), "{msg}");

    fig.series.clear();
    let err = render(&fig, tmp.path(), "x").unwrap_err();
    assert!(matches!(&err, ReportError::NoSeries { figure } if figure == "Tip position tracking"));
    assert!(err.to_string().contains("Tip position tracking"));

    let err = render(&tracking_figure(), tmp.path(), "a/b").unwrap_err();
    assert!(matches!(err, ReportError::InvalidPath { .. }));
}

/// Writes sample plots to `$PLIANT_REPORT_SAMPLE_DIR` for a person to look at.
#[test]
fn sample_plots_for_inspection() {
    if let Some(dir) = std::env::var_os("PLIANT_REPORT_SAMPLE_DIR") {
        let dir = Path::new(&dir);
        render(&loss_figure(), dir, "sample_loss").unwrap();
        render(&tracking_figure(), dir, "sample_tracking").unwrap();
    }
}

/// Writes the edge-case figures to `$PLIANT_REPORT_SAMPLE_DIR` too.
#[test]
fn sample_edge_cases_for_inspection() {
    if let Some(dir) = std::env::var_os("PLIANT_REPORT_SAMPLE_DIR") {
        let dir = Path::new(&dir);
        let cases = [
            (true, vec![0.0, 1.0, 2.0], vec![2.0, 3.0, 8.0]),
            (true, vec![0.0, 1.0, 2.0], vec![1e-12, 1e-3, 1e12]),
            (false, vec![-1e9, 1e9], vec![1e-9, 2e-9]),
        ];
        for (i, (log_y, x, y)) in cases.into_iter().enumerate() {
            let fig = Figure {
                title: format!("edge {i}"),
                x_label: "x".into(),
                y_label: "y".into(),
                log_y,
                series: vec![Series::new(format!("s{i}"), x, y)],
            };
            render(&fig, dir, &format!("edge{i}")).unwrap();
        }
    }
}
