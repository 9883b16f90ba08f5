//! Writing an evaluation: `results.json` (everything, with the resolved configuration),
//! `results.md` (the paper-style table row), the figures (`recall_at_n.png`,
//! `precision_recall.png`, `fss_matrix.png`) and the descriptors as `.npy`, so the Python
//! evaluator can be run on exactly the same numbers.

use std::path::{Path, PathBuf};

use super::EvalError;
use super::metrics;
use super::run::Evaluation;
use crate::figure::{self, Chart, Series};
use crate::fsutil::IoError;
use crate::npy;

/// Queries and clean twins shown in the FSS matrix, at most (evenly spaced).
pub const FSS_MATRIX_SIZE: usize = 100;

/// The header of the Markdown table.
pub const TABLE_HEADER: &str = "| protocol | seq | weather | mode | descriptor | R@1 | R@5 | R@1% | F1max | SSIM | FSS | queries | database |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|";

fn fmt(v: Option<f64>) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v:.3}"),
        _ => "-".into(),
    }
}

/// The table row of one evaluation.
pub fn table_row(e: &Evaluation) -> String {
    let c = &e.config;
    let p = &e.place;
    let protocol = match c.boreas {
        Some(split) => format!("{} ({})", c.protocol.name(), split.name()),
        None => c.protocol.name().to_owned(),
    };
    format!(
        "| {protocol} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} ({} counted) | {} |",
        if c.query_seqs == [c.seq.clone()] {
            c.seq.clone()
        } else {
            format!("{} vs {}", c.seq, c.query_seqs.join("+"))
        },
        c.weather.name(),
        c.mode.name(),
        c.descriptor,
        fmt(Some(p.recall_1)),
        fmt(Some(p.recall_5)),
        fmt(Some(p.recall_1_percent)),
        fmt(Some(p.f1max)),
        fmt(e.ssim),
        fmt(e.fss),
        e.queries,
        p.queries_counted,
        e.database,
    )
}

fn write_text(path: &Path, text: &str) -> Result<(), EvalError> {
    std::fs::write(path, text).map_err(IoError::at(path))?;
    Ok(())
}

fn write_rows(path: &Path, rows: &[Vec<f32>]) -> Result<(), EvalError> {
    let dim = rows.first().map_or(0, Vec::len);
    let flat: Vec<f32> = rows.iter().flatten().copied().collect();
    npy::write(path, &[rows.len(), dim], &flat)?;
    Ok(())
}

fn label(e: &Evaluation) -> String {
    format!(
        "{} {} {}",
        e.config.descriptor,
        e.config.mode.name(),
        e.config.weather.name()
    )
}

/// Writes every output of `e` into `out` (created); returns the files written.
pub fn write(out: &Path, e: &Evaluation) -> Result<Vec<PathBuf>, EvalError> {
    std::fs::create_dir_all(out).map_err(IoError::at(out))?;
    let mut written = Vec::new();
    let mut file = |name: &str| {
        let path = out.join(name);
        written.push(path.clone());
        path
    };

    let json = serde_json::to_string_pretty(e).map_err(|err| IoError {
        path: out.join("results.json"),
        source: std::io::Error::other(err),
    })?;
    write_text(&file("results.json"), &json)?;
    let c = &e.config;
    let md = format!(
        "# itdnet eval: {} {} {} {}\n\n{TABLE_HEADER}\n{}\n\n\
         R@N over the {} queries with a true match within {} m{}; R@1% = R@{}. F1max is the \
         best F1 over thresholds on the top-1 distance (threshold {:.4}; OverlapTransformer's \
         rules, the paper does not define its F1). SSIM: the images the LPR saw against their \
         clean twins; FSS: mean cosine of their descriptors. Stride {}. Providers (LDR, LPR): \
         {}.\n",
        c.protocol.name(),
        c.seq,
        c.weather.name(),
        c.mode.name(),
        table_row(e),
        e.place.queries_counted,
        c.radius,
        c.exclude_recent
            .map(|r| format!(", database frames more than {r} frames before the query"))
            .unwrap_or_default(),
        e.place.top_one_percent,
        e.place.threshold,
        c.stride,
        c.providers
            .as_ref()
            .map(|p| p.join(", "))
            .unwrap_or_else(|| "none (Scan Context)".into()),
    );
    write_text(&file("results.md"), &md)?;

    let curve: Vec<(f64, f64)> = e
        .place
        .recall_curve
        .iter()
        .enumerate()
        .map(|(i, &r)| ((i + 1) as f64, r))
        .collect();
    figure::line_chart(
        &Chart {
            title: "RECALL@N".into(),
            x_label: "N".into(),
            y_label: "RECALL".into(),
            x_range: (1.0, curve.len().max(2) as f64),
            y_range: (0.0, 1.0),
        },
        &[Series {
            label: label(e),
            points: curve,
        }],
    )
    .save(&file("recall_at_n.png"))?;
    figure::line_chart(
        &Chart {
            title: "PRECISION-RECALL".into(),
            x_label: "RECALL".into(),
            y_label: "PRECISION".into(),
            x_range: (0.0, 1.0),
            y_range: (0.0, 1.0),
        },
        &[Series {
            label: label(e),
            points: e
                .place
                .sweep
                .iter()
                .map(|p| (p.recall, p.precision))
                .collect(),
        }],
    )
    .save(&file("precision_recall.png"))?;
    if !e.clean_descriptors.is_empty() {
        let n = e.query_descriptors.len().min(FSS_MATRIX_SIZE);
        let pick: Vec<usize> = (0..n)
            .map(|i| i * e.query_descriptors.len() / n.max(1))
            .collect();
        let values: Vec<f64> = pick
            .iter()
            .flat_map(|&i| {
                pick.iter().map(move |&j| {
                    // A fused query descriptor carries Scan Context after the learned part
                    // that its clean twin holds alone.
                    let clean = &e.clean_descriptors[j];
                    metrics::cosine(&e.query_descriptors[i][..clean.len()], clean)
                })
            })
            .collect();
        let lo = values
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
            .min(1.0);
        figure::heatmap("FSS: QUERY X CLEAN COSINE", &values, n, n, (lo, 1.0))
            .save(&file("fss_matrix.png"))?;
        write_rows(&file("query_clean.npy"), &e.clean_descriptors)?;
    }
    write_rows(&file("database.npy"), &e.database_descriptors)?;
    write_rows(&file("queries.npy"), &e.query_descriptors)?;
    let p = &e.positions;
    let (db_pos, q_pos, db_frames, q_frames) =
        (&p.database, &p.queries, &p.database_frames, &p.query_frames);
    let f = |v: &[[f64; 3]]| v.iter().flatten().map(|&x| x as f32).collect::<Vec<f32>>();
    npy::write(
        &file("database_positions.npy"),
        &[db_pos.len(), 3],
        &f(db_pos),
    )?;
    npy::write(&file("query_positions.npy"), &[q_pos.len(), 3], &f(q_pos))?;
    let frames = |v: &[u32]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    npy::write(
        &file("database_frames.npy"),
        &[db_frames.len()],
        &frames(db_frames),
    )?;
    npy::write(
        &file("query_frames.npy"),
        &[q_frames.len()],
        &frames(q_frames),
    )?;
    Ok(written)
}
