//! Place-recognition and restoration metrics with the protocols of
//! `../shared/reference/ITDNET.md` ("Evaluation"), defined exactly as
//! `training/itdnet_training/metrics.py` defines them, so that both give equal numbers on
//! the same descriptors (the parity test).
//!
//! Every query is searched among the database entries it may match (`eligible`: in one
//! sequence only frames more than `exclude_recent` earlier; across runs, all), nearest
//! first, ties going to the lower database index. A query *counts* when one of its
//! eligible entries lies within the radius (a true match).
//!
//! - R@N: share of counted queries with a true match among their N nearest.
//! - R@1%: R@N with N = ceil(1 % of the database size).
//! - F1max: the best F1 over thresholds on the top-1 distance, with OverlapTransformer's
//!   rules over all searched queries: accepted (distance <= threshold) and correct is a
//!   TP, accepted and wrong a FP, rejected while a true match exists a FN. The paper does
//!   not define its F1; this is what we report.
//! - FSS: mean cosine between the descriptors of restored scans and of their clean twins.
//!
//! Distances are computed in f64 from the f32 descriptors, as NumPy does.

use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;

/// Which database entries each query may match, and which of those are true matches:
/// two row-major `queries x database` masks.
#[derive(Clone, Debug, PartialEq)]
pub struct Protocol {
    /// Number of queries (rows).
    pub queries: usize,
    /// Number of database entries (columns).
    pub database: usize,
    /// `eligible[q * database + m]`: query q may match entry m.
    pub eligible: Vec<bool>,
    /// Eligible and within the radius.
    pub truth: Vec<bool>,
}

impl Protocol {
    /// The masks from positions: with `exclude_recent` (the KITTI protocol: queries and
    /// database are the same frames of one sequence, `frames` their frame numbers), query
    /// i may match only frames j with `frames[j] < frames[i] - exclude_recent`; without,
    /// every entry. A true match lies within `radius` metres, inclusive.
    pub fn new(
        query_positions: &[Vector3<f64>],
        database_positions: &[Vector3<f64>],
        radius: f64,
        exclude_recent: Option<(u32, &[u32])>,
    ) -> Self {
        let (q, m) = (query_positions.len(), database_positions.len());
        let mut eligible = vec![true; q * m];
        let mut truth = vec![false; q * m];
        for i in 0..q {
            for j in 0..m {
                let k = i * m + j;
                if let Some((recent, frames)) = exclude_recent {
                    eligible[k] = i64::from(frames[j]) < i64::from(frames[i]) - i64::from(recent);
                }
                truth[k] =
                    eligible[k] && (query_positions[i] - database_positions[j]).norm() <= radius;
            }
        }
        Self {
            queries: q,
            database: m,
            eligible,
            truth,
        }
    }

    fn eligible_row(&self, q: usize) -> &[bool] {
        &self.eligible[q * self.database..(q + 1) * self.database]
    }

    fn truth_row(&self, q: usize) -> &[bool] {
        &self.truth[q * self.database..(q + 1) * self.database]
    }

    /// Whether query `q` has a true match.
    pub fn counts(&self, q: usize) -> bool {
        self.truth_row(q).iter().any(|&t| t)
    }

    /// Whether query `q` has an entry to search.
    pub fn searched(&self, q: usize) -> bool {
        self.eligible_row(q).iter().any(|&e| e)
    }
}

/// The nearest eligible entries of each query, nearest first: `None` past a query's
/// eligible entries (NumPy's index -1, distance inf).
pub type Ranking = Vec<Vec<Option<(usize, f64)>>>;

/// Euclidean distance in f64.
pub fn euclidean(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = f64::from(x) - f64::from(y);
            d * d
        })
        .sum::<f64>()
        .sqrt()
}

/// The `k` nearest eligible entries of every query under `distance(query, entry)`, ties
/// to the lower entry index; queries in parallel.
pub fn rank_by<F>(protocol: &Protocol, k: usize, distance: F) -> Ranking
where
    F: Fn(usize, usize) -> f64 + Sync,
{
    (0..protocol.queries)
        .into_par_iter()
        .map(|q| {
            let row: Vec<(usize, f64)> = protocol
                .eligible_row(q)
                .iter()
                .enumerate()
                .filter(|(_, e)| **e)
                .map(|(m, _)| (m, distance(q, m)))
                .collect();
            nearest(row, k)
        })
        .collect()
}

/// Each query's entries of `ranking` ordered anew by `distance(query, entry)`, the `k`
/// nearest kept: a shortlist re-ranked by a finer comparison.
pub fn rerank<F>(ranking: Ranking, k: usize, distance: F) -> Ranking
where
    F: Fn(usize, usize) -> f64 + Sync,
{
    ranking
        .into_par_iter()
        .enumerate()
        .map(|(q, row)| {
            let row = row
                .into_iter()
                .flatten()
                .map(|(m, _)| (m, distance(q, m)))
                .collect();
            nearest(row, k)
        })
        .collect()
}

/// The `k` nearest of (entry, distance), padded with `None`.
fn nearest(mut row: Vec<(usize, f64)>, k: usize) -> Vec<Option<(usize, f64)>> {
    // Stable: equal distances keep index order.
    row.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut out: Vec<Option<(usize, f64)>> = row.into_iter().take(k).map(Some).collect();
    out.resize(k, None);
    out
}

/// [`rank_by`] with the Euclidean distance between descriptors (rows of equal length).
///
/// Computed as NumPy's `rank` does: the squared distance expanded as
/// |q|^2 + |d|^2 - 2 q.d in f64, clamped at 0, then the square root, so that ties and
/// near-ties order the same way in both.
pub fn rank(queries: &[Vec<f32>], database: &[Vec<f32>], protocol: &Protocol, k: usize) -> Ranking {
    let sq = |v: &[f32]| v.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>();
    let qn: Vec<f64> = queries.iter().map(|v| sq(v)).collect();
    let dn: Vec<f64> = database.iter().map(|v| sq(v)).collect();
    rank_by(protocol, k, |q, m| {
        let dot: f64 = queries[q]
            .iter()
            .zip(&database[m])
            .map(|(&a, &b)| f64::from(a) * f64::from(b))
            .sum();
        (qn[q] + dn[m] - 2.0 * dot).max(0.0).sqrt()
    })
}

/// R@1 .. R@n_max over the counted queries; NaN where no query counts.
pub fn recall_curve(ranking: &Ranking, protocol: &Protocol, n_max: usize) -> Vec<f64> {
    let counted: Vec<usize> = (0..protocol.queries)
        .filter(|&q| protocol.counts(q))
        .collect();
    if counted.is_empty() {
        return vec![f64::NAN; n_max];
    }
    let mut hits = vec![0usize; n_max];
    for &q in &counted {
        let truth = protocol.truth_row(q);
        let first = ranking[q]
            .iter()
            .take(n_max)
            .position(|hit| hit.is_some_and(|(m, _)| truth[m]));
        if let Some(first) = first {
            hits[first..].iter_mut().for_each(|h| *h += 1);
        }
    }
    hits.iter()
        .map(|&h| h as f64 / counted.len() as f64)
        .collect()
}

/// One threshold of the sweep on the top-1 distance.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct OperatingPoint {
    /// Top-1 distances at or below it are accepted.
    pub threshold: f64,
    /// TP / (TP + FP).
    pub precision: f64,
    /// TP / (TP + FN).
    pub recall: f64,
    /// 2 TP / (2 TP + FP + FN).
    pub f1: f64,
}

/// Every threshold worth trying (each distinct top-1 distance, the last of a run of equal
/// ones), from each searched query's top-1 distance, whether that top-1 is a true match,
/// and whether the query has one; in increasing threshold.
pub fn sweep(distances: &[f64], correct: &[bool], has_match: &[bool]) -> Vec<OperatingPoint> {
    let mut order: Vec<usize> = (0..distances.len()).collect();
    order.sort_by(|&a, &b| distances[a].total_cmp(&distances[b]));
    let matches = has_match.iter().filter(|&&h| h).count();
    let (mut tp, mut fp, mut accepted_with_match) = (0usize, 0usize, 0usize);
    let mut points = Vec::new();
    for (i, &q) in order.iter().enumerate() {
        if correct[q] {
            tp += 1;
        } else {
            fp += 1;
        }
        if has_match[q] {
            accepted_with_match += 1;
        }
        let last = order
            .get(i + 1)
            .is_none_or(|&next| distances[next] != distances[q]);
        if !last {
            continue;
        }
        let fn_ = matches - accepted_with_match;
        let f1 = 2.0 * tp as f64 / (2 * tp + fp + fn_).max(1) as f64;
        points.push(OperatingPoint {
            threshold: distances[q],
            precision: tp as f64 / (tp + fp) as f64,
            recall: tp as f64 / (tp + fn_).max(1) as f64,
            f1,
        });
    }
    points
}

/// (F1max, its threshold) over [`sweep`]'s points: the first of the best; (0, -inf) when
/// no threshold gives a TP.
pub fn f1_max(points: &[OperatingPoint]) -> (f64, f64) {
    let mut best: Option<&OperatingPoint> = None;
    for p in points {
        if best.is_none_or(|b| p.f1 > b.f1) {
            best = Some(p);
        }
    }
    match best {
        Some(b) if b.f1 > 0.0 => (b.f1, b.threshold),
        _ => (0.0, f64::NEG_INFINITY),
    }
}

/// The place-recognition figures of one evaluation.
#[derive(Clone, Debug, Serialize)]
pub struct PlaceMetrics {
    /// R@1.
    #[serde(rename = "recall@1")]
    pub recall_1: f64,
    /// R@5.
    #[serde(rename = "recall@5")]
    pub recall_5: f64,
    /// R@1%.
    #[serde(rename = "recall@1%")]
    pub recall_1_percent: f64,
    /// R@1 .. R@`curve`.
    pub recall_curve: Vec<f64>,
    /// F1max over the top-1 threshold sweep.
    pub f1max: f64,
    /// Its threshold.
    pub threshold: f64,
    /// Queries with a true match.
    pub queries_counted: usize,
    /// Queries with an eligible entry.
    pub queries_searched: usize,
    /// ceil(1 % of the database).
    pub top_one_percent: usize,
    /// The threshold sweep (precision-recall curve), increasing threshold.
    pub sweep: Vec<OperatingPoint>,
}

/// R@1, R@5, R@1%, the R@N curve (N = 1..curve), F1max with its threshold and sweep, from
/// a ranking at least `max(curve, ceil(1 % of the database), 5)` deep.
pub fn place_recognition(ranking: &Ranking, protocol: &Protocol, curve: usize) -> PlaceMetrics {
    let one_percent = one_percent(protocol.database);
    let depth = depth(protocol.database, curve);
    let recalls = recall_curve(ranking, protocol, depth);
    let (mut distances, mut correct, mut has_match) = (Vec::new(), Vec::new(), Vec::new());
    for q in (0..protocol.queries).filter(|&q| protocol.searched(q)) {
        // A searched query has at least one eligible entry, so a top-1.
        if let Some(Some((m, d))) = ranking[q].first() {
            distances.push(*d);
            correct.push(protocol.truth_row(q)[*m]);
            has_match.push(protocol.counts(q));
        }
    }
    let points = sweep(&distances, &correct, &has_match);
    let (f1, threshold) = f1_max(&points);
    PlaceMetrics {
        recall_1: recalls[0],
        recall_5: recalls[4],
        recall_1_percent: recalls[one_percent - 1],
        recall_curve: recalls[..curve].to_vec(),
        f1max: f1,
        threshold,
        queries_counted: (0..protocol.queries)
            .filter(|&q| protocol.counts(q))
            .count(),
        queries_searched: distances.len(),
        top_one_percent: one_percent,
        sweep: points,
    }
}

/// ceil(1 % of `database`), at least 1.
pub fn one_percent(database: usize) -> usize {
    (database as f64 * 0.01).ceil().max(1.0) as usize
}

/// How deep a ranking [`place_recognition`] needs.
pub fn depth(database: usize, curve: usize) -> usize {
    curve.max(one_percent(database)).max(5)
}

/// Cosine of two vectors in f64 (0 when either is zero).
pub fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| f64::from(x) * f64::from(y))
        .sum();
    let na = a.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>().sqrt();
    let nb = b.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>().sqrt();
    if na == 0.0 || nb == 0.0 {
        0.0
    } else {
        dot / (na * nb)
    }
}

/// Feature similarity score: the mean cosine between the descriptors of restored scans
/// and of their clean twins, pair by pair; NaN for no pair.
pub fn fss(restored: &[Vec<f32>], clean: &[Vec<f32>]) -> f64 {
    let n = restored.len().min(clean.len());
    if n == 0 {
        return f64::NAN;
    }
    restored
        .iter()
        .zip(clean)
        .map(|(r, c)| cosine(r, c))
        .sum::<f64>()
        / n as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(xs: &[f64]) -> Vec<Vector3<f64>> {
        xs.iter().map(|&x| Vector3::new(x, 0.0, 0.0)).collect()
    }

    #[test]
    fn kitti_protocol_excludes_recent_frames_by_frame_number() {
        // Frames 0, 10, 60, 70 at positions 0, 100, 1, 200: frame 60 revisits frame 0
        // (1 m); frame 70 sees 0 and 10 but neither is within 5 m.
        let frames = [0, 10, 60, 70];
        let p = Protocol::new(
            &line(&[0., 100., 1., 200.]),
            &line(&[0., 100., 1., 200.]),
            5.0,
            Some((50, &frames)),
        );
        assert_eq!(p.eligible_row(2), &[true, false, false, false]);
        assert_eq!(p.eligible_row(3), &[true, true, false, false]);
        assert!(p.counts(2));
        assert!(!p.counts(3));
        assert!(p.searched(3));
        assert!(!p.searched(0));
    }

    #[test]
    fn recalls_and_f1_on_a_hand_made_case() {
        // Database at x = 0, 10, 20, 30; queries at x = 0, 10, 20, 100 (the last has no
        // true match). Descriptors in 1-D: query 0 is nearest entry 0 (right), query 1
        // nearest entry 2 then entry 1 (right at rank 2), query 2 nearest entry 2 (right),
        // query 3 nearest entry 3 (wrong: nothing within 5 m).
        let p = Protocol::new(
            &line(&[0., 10., 20., 100.]),
            &line(&[0., 10., 20., 30.]),
            5.0,
            None,
        );
        let db = vec![vec![0.0f32], vec![1.0], vec![2.0], vec![3.0]];
        let q = vec![vec![0.1f32], vec![1.7], vec![2.05], vec![3.2]];
        let ranking = rank(&q, &db, &p, 5);
        assert_eq!(ranking[1][0].map(|h| h.0), Some(2));
        assert_eq!(ranking[1][1].map(|h| h.0), Some(1));
        assert!(
            ranking[0][4].is_none(),
            "4 entries, 5 asked: the fifth is None"
        );
        let m = place_recognition(&ranking, &p, 3);
        // Three counted queries: two right at rank 1, one at rank 2.
        assert_eq!(m.queries_counted, 3);
        assert!((m.recall_1 - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(m.recall_curve[1], 1.0);
        assert_eq!(m.recall_5, 1.0);
        assert_eq!(m.top_one_percent, 1);
        // Top-1 distances: q2 0.05 (TP), q0 0.1 (TP), q3 0.2 (FP, no match), q1 0.3 (FP).
        // Threshold 0.1: TP 2, FP 0, FN 1 (q1) -> F1 = 4 / 5.
        assert!((m.f1max - 0.8).abs() < 1e-12, "{}", m.f1max);
        assert!((m.threshold - 0.1).abs() < 1e-6);
        let last = m.sweep.last().unwrap();
        assert_eq!((last.precision, last.recall), (0.5, 1.0));
    }

    #[test]
    fn ties_go_to_the_lower_index_and_equal_distances_are_one_threshold() {
        let p = Protocol::new(&line(&[0., 0.]), &line(&[0., 0.]), 5.0, None);
        let db = vec![vec![1.0f32], vec![1.0]];
        let q = vec![vec![0.0f32], vec![0.0]];
        let ranking = rank(&q, &db, &p, 2);
        assert_eq!(ranking[0][0].map(|h| h.0), Some(0));
        let points = sweep(&[1.0, 1.0], &[true, false], &[true, true]);
        assert_eq!(points.len(), 1);
        assert_eq!(points[0].precision, 0.5);
    }

    #[test]
    fn rerank_reorders_only_the_shortlist_by_the_finer_distance() {
        let p = Protocol::new(&line(&[0.]), &line(&[0., 1., 2., 3.]), 5.0, None);
        let db = vec![vec![0.0f32], vec![1.0], vec![2.0], vec![3.0]];
        let shortlist = rank(&[vec![0.0f32]], &db, &p, 3); // entries 0, 1, 2
        let finer = |_q: usize, m: usize| [3.0, 2.0, 1.0, 0.0][m];
        let ranking = rerank(shortlist, 2, finer);
        // Entry 3 is nearest by the finer distance but was not shortlisted.
        assert_eq!(ranking[0], vec![Some((2, 1.0)), Some((1, 2.0))]);
    }

    #[test]
    fn no_counted_query_gives_nan_recall_and_zero_f1() {
        let p = Protocol::new(&line(&[0.]), &line(&[100.]), 5.0, None);
        let ranking = rank(&[vec![0.0f32]], &[vec![0.0f32]], &p, 5);
        let m = place_recognition(&ranking, &p, 5);
        assert!(m.recall_1.is_nan());
        assert_eq!((m.f1max, m.threshold), (0.0, f64::NEG_INFINITY));
    }

    #[test]
    fn fss_is_the_mean_cosine() {
        let r = vec![vec![1.0f32, 0.0], vec![1.0, 1.0]];
        let c = vec![vec![1.0f32, 0.0], vec![1.0, 0.0]];
        let expected = (1.0 + 1.0 / 2f64.sqrt()) / 2.0;
        assert!((fss(&r, &c) - expected).abs() < 1e-12);
    }
}
