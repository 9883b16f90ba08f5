//! The learned bird's-eye grid: an LPR whose manifest has a `grid` emits, after its
//! descriptor, `features` values per azimuth sector of the scan (training's
//! `BEVConfig.grid`, docs/training.md). Two grids are compared at the best of every
//! circular shift of their sectors, as Scan Context compares its polar grids: the alignment
//! a heading-invariant descriptor cannot search. A map indexes the descriptor (the key) and
//! re-ranks its nearest scans by this distance.

use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use super::Comparison;
use crate::model::manifest::{GridSpec, Manifest};

/// A query grid's spectra and squared norm ([`Grid::prepare`]).
pub struct PreparedGrid {
    spectra: Vec<Vec<Complex<f64>>>,
    norm2: f64,
}

/// How grids of one export compare: their place in the graph's row and the FFT plans. The
/// FFTs run in f64: a distance is the square root of 2 - 2 cos, so an f32 cosine's rounding
/// near 1 (1e-7) would read as a distance of 5e-4 to 1e-3 between a scan and itself.
#[derive(Clone)]
pub struct Grid {
    /// Where the grid starts in the row: the descriptor's length.
    offset: usize,
    features: usize,
    sectors: usize,
    forward: Arc<dyn Fft<f64>>,
    inverse: Arc<dyn Fft<f64>>,
}

impl std::fmt::Debug for Grid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Grid")
            .field("offset", &self.offset)
            .field("features", &self.features)
            .field("sectors", &self.sectors)
            .finish()
    }
}

impl Grid {
    /// The grid of rows `offset + features * sectors` long, the grid last.
    pub fn new(offset: usize, spec: GridSpec) -> Self {
        let mut planner = FftPlanner::new();
        Self {
            offset,
            features: spec.features,
            sectors: spec.sectors,
            forward: planner.plan_fft_forward(spec.sectors),
            inverse: planner.plan_fft_inverse(spec.sectors),
        }
    }

    /// The grid of graphs whose manifest declares one.
    pub fn of(manifest: &Manifest) -> Option<Self> {
        manifest
            .grid
            .map(|spec| Self::new(manifest.key_size(), spec))
    }

    /// The descriptor: what the map's index searches.
    pub fn key<'a>(&self, row: &'a [f32]) -> &'a [f32] {
        &row[..self.offset.min(row.len())]
    }

    /// The euclidean distance of two unit grids at their best circular shift,
    /// `sqrt(2 - 2 max_k <query, candidate rolled by k sectors>)`, and the yaw of that
    /// shift (the image's columns, hence the sectors, run clockwise). The inner product is
    /// divided by the grids' norms, which the graphs make 1 up to rounding.
    pub fn distance(&self, query: &[f32], candidate: &[f32]) -> Comparison {
        self.distance_from(&self.prepare(query), candidate)
    }

    /// The query's side of [`Grid::distance`], made once for all of its candidates: the
    /// spectrum of each of its feature rows.
    pub fn prepare(&self, query: &[f32]) -> PreparedGrid {
        let grid = self.grid(query);
        PreparedGrid {
            spectra: grid
                .chunks_exact(self.sectors)
                .map(|row| self.spectrum(row))
                .collect(),
            norm2: norm2(grid),
        }
    }

    /// The grid part of a row.
    fn grid<'a>(&self, row: &'a [f32]) -> &'a [f32] {
        let end = (self.offset + self.features * self.sectors).min(row.len());
        &row[self.offset.min(end)..end]
    }

    /// [`Grid::distance`] of a prepared query.
    pub fn distance_from(&self, query: &PreparedGrid, candidate: &[f32]) -> Comparison {
        let n = self.sectors;
        let mut cross = vec![Complex::<f64>::default(); n];
        let mut buffer = vec![Complex::<f64>::default(); n];
        let grid = self.grid(candidate);
        for (q, c) in query.spectra.iter().zip(grid.chunks_exact(n)) {
            for (b, &v) in buffer.iter_mut().zip(c) {
                *b = Complex::new(f64::from(v), 0.0);
            }
            self.forward.process(&mut buffer);
            for (acc, (q, c)) in cross.iter_mut().zip(q.iter().zip(&buffer)) {
                *acc += q * c.conj();
            }
        }
        // cross's inverse at k: sum over sectors j of query[j + k] * candidate[j].
        self.inverse.process(&mut cross);
        let norms = (query.norm2 * norm2(grid)).sqrt().max(f64::MIN_POSITIVE);
        let (shift, best) = cross
            .iter()
            .map(|v| v.re / n as f64 / norms)
            .enumerate()
            .fold(
                (0, f64::NEG_INFINITY),
                |b, (k, s)| if s > b.1 { (k, s) } else { b },
            );
        // A shift of k sectors clockwise is a yaw of -k sectors: n - k, in (-180, 180].
        let yaw = ((n - shift) % n) as f32 * 360.0 / n as f32;
        Comparison {
            distance: (2.0 - 2.0 * best).max(0.0).sqrt() as f32,
            yaw_deg: Some(if yaw > 180.0 { yaw - 360.0 } else { yaw }),
        }
    }

    fn spectrum(&self, values: &[f32]) -> Vec<Complex<f64>> {
        let mut buffer: Vec<Complex<f64>> = (values.iter())
            .map(|&v| Complex::new(f64::from(v), 0.0))
            .collect();
        self.forward.process(&mut buffer);
        buffer
    }
}

/// The squared norm of `values`, in f64.
fn norm2(values: &[f32]) -> f64 {
    values.iter().map(|&v| f64::from(v) * f64::from(v)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(values: Vec<f32>) -> Vec<f32> {
        let norm = values.iter().map(|v| v * v).sum::<f32>().sqrt();
        values.into_iter().map(|v| v / norm).collect()
    }

    /// A row: a 2-long descriptor, then a 3 x 8 grid.
    fn row(grid: &[f32]) -> Vec<f32> {
        [&[1.0, 0.0][..], grid].concat()
    }

    fn grid() -> Grid {
        Grid::new(
            2,
            GridSpec {
                features: 3,
                sectors: 8,
            },
        )
    }

    fn rolled(values: &[f32], by: usize) -> Vec<f32> {
        values
            .chunks_exact(8)
            .flat_map(|f| (0..8).map(move |j| f[(j + 8 - by) % 8]))
            .collect()
    }

    #[test]
    fn a_grid_rolled_by_some_sectors_is_at_distance_zero_with_the_yaw_of_the_roll() {
        let values = unit((0..24).map(|i| ((i * 7) % 11) as f32 - 4.0).collect());
        let g = grid();
        let same = g.distance(&row(&values), &row(&values));
        // Exactly: no f32 rounding of the cosine shows through the square root.
        assert!(same.distance < 1e-6, "{same:?}");
        assert!(
            same.yaw_deg
                .is_some_and(|y| y == 0.0 && y.is_sign_positive())
        );
        // The query sees the map scan's sector j at j + 2: turned 2 sectors clockwise.
        let turned = g.distance(&row(&rolled(&values, 2)), &row(&values));
        assert!(turned.distance < 1e-6, "{turned:?}");
        assert_eq!(turned.yaw_deg, Some(-90.0));
        assert_eq!(g.key(&row(&values)), &[1.0, 0.0]);
    }

    #[test]
    fn distance_is_that_of_the_best_shift_by_brute_force() {
        let a = unit((0..24).map(|i| ((i * 5) % 7) as f32 - 3.0).collect());
        let b = unit((0..24).map(|i| ((i * 3) % 13) as f32 - 6.0).collect());
        let best = (0..8)
            .map(|k| {
                rolled(&b, k)
                    .iter()
                    .zip(&a)
                    .map(|(x, y)| x * y)
                    .sum::<f32>()
            })
            .fold(f32::NEG_INFINITY, f32::max);
        let d = grid().distance(&row(&a), &row(&b)).distance;
        assert!((d - (2.0 - 2.0 * best).sqrt()).abs() < 1e-4, "{d} {best}");
    }
}
