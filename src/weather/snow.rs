//! Snowfall: the geometric model of Hahner et al. 2022, or LISA's drop model with snow's
//! size distribution as the faster option.
//!
//! Geometric model, per beam with its target at range r0. The beam is a wedge of the
//! divergence angle in its scan plane. Flakes are spheres; those the plane cuts are disks
//! whose chord depends on a uniform height offset through the sphere. Flakes nearer than
//! the target that reach into the wedge each occlude a share of it (nearer flakes shadow
//! farther ones). Every contributor (each visible flake, and the target with what is left
//! of the beam) adds a sin^2 pulse of amplitude rho_j share_j / r_j^2 to the received
//! waveform; its strongest peak is the return. A peak within 0.2 m of the target only
//! changes its intensity; farther, the point moves to the flake and is a snow point. Then
//! the noise-floor cut: a return weaker than the detection threshold (0.7 x the floor) is
//! lost, so weak, distant returns behind many flakes vanish.
//!
//! Flakes in the wedge are a Poisson process: a flake of chord c at range r reaches into
//! the wedge when its centre lies within (divergence r + c) / 2 of the beam's axis, so
//! the count splits into flakes met by the beam's width (density proportional to r) and
//! flakes met by their own width (chord-weighted sizes, uniform in range). Adjacent beams
//! draw their flakes independently: a ring's beams are about one divergence apart.

use std::f64::consts::PI;
use std::str::FromStr;

use rand::RngExt;
use rand_distr::Exp1;
use serde::Serialize;

use super::rain::{self, Particles};
use super::{
    LABEL_SCENE, LABEL_WEATHER, Output, Rng, Sensor, Severity, WeatherError, poisson, require,
};
use crate::lidar::points::{Point, PointCloud};

const SPEED_OF_LIGHT: f64 = 299_792_458.0;
/// Half-power width tau_H of the pulse in the snow model, s.
const PULSE_HALF_POWER_WIDTH: f64 = 10e-9;
/// Density of the snow, g/cm^3.
const SNOW_DENSITY: f64 = 0.1;
/// Flake diameter in the rain-equivalence formula, in the unit the formula takes (m).
const EQUIVALENCE_DIAMETER: f64 = 0.003;
/// Largest flake, mm.
const FLAKE_CAP_MM: f64 = 20.0;
/// Lidar ratio (extinction over backscatter) of ice crystals, sr. A flake, D >> lambda,
/// has extinction cross-section 2A and so backscatters 2A / S per sr; a Lambertian disk of
/// reflectance rho backscatters rho A / pi: the flake echoes like rho = 2 pi / S ~ 0.25.
/// (An aggregate of crystals has many faces; LISA's single Fresnel reflection, 0.017,
/// would leave even heavy snow nearly invisible.)
const ICE_LIDAR_RATIO: f64 = 25.0;
/// Step of the waveform grid the strongest peak is searched on, m.
const WAVEFORM_STEP: f64 = 0.1;
/// A peak this near the target is the target's own return, m.
const SAME_TARGET: f64 = 0.2;
/// Flakes nearer than this are not drawn: the wedge model of the beam holds from where the
/// beam and the receiver's field fully overlap, m.
const NEAREST_FLAKE: f64 = 1.0;

/// Which snow model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SnowModel {
    /// Hahner et al. 2022: flakes occluding the beam, waveform peaks, noise-floor cut.
    Geometric,
    /// LISA: the rain drop model with snow's size distribution; about twice as fast.
    Lisa,
}

impl FromStr for SnowModel {
    type Err = WeatherError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "geometric" => Ok(SnowModel::Geometric),
            "lisa" => Ok(SnowModel::Lisa),
            other => Err(WeatherError::UnknownName {
                what: "snow model",
                name: other.to_owned(),
                expected: "geometric, lisa".into(),
            }),
        }
    }
}

/// Snowfall parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SnowParams {
    /// Snowfall rate, mm/h of water equivalent.
    pub rate_mm_h: f64,
    /// Terminal velocity of the flakes, m/s.
    pub terminal_velocity_m_s: f64,
    /// Which model.
    pub model: SnowModel,
}

impl SnowParams {
    /// Robo3D's levels: (0.5 mm/h, 2.0 m/s), (1.0, 1.6), (2.5, 1.6), geometric model.
    pub fn preset(severity: Severity) -> Self {
        let (rate_mm_h, terminal_velocity_m_s) = severity.pick((0.5, 2.0), (1.0, 1.6), (2.5, 1.6));
        Self {
            rate_mm_h,
            terminal_velocity_m_s,
            model: SnowModel::Geometric,
        }
    }

    /// The rain rate of the same water flux, mm/h: (r_s / (487 rho_s D v))^1.5.
    pub fn equivalent_rain_rate(&self) -> f64 {
        (self.rate_mm_h
            / (487.0 * SNOW_DENSITY * EQUIVALENCE_DIAMETER * self.terminal_velocity_m_s))
            .powf(1.5)
    }

    /// Share of the air's volume that flakes fill: r_s / (3.6e6 rho_s v).
    pub fn volume_occupancy(&self) -> f64 {
        self.rate_mm_h / (3.6e6 * SNOW_DENSITY * self.terminal_velocity_m_s)
    }

    pub(crate) fn validate(&self) -> Result<(), WeatherError> {
        // WEATHER.md's ranges; 10 mm/h of water is about 10 cm of snow an hour.
        require(
            self.rate_mm_h > 0.0 && self.rate_mm_h <= 10.0,
            "snowfall rate (mm/h)",
            self.rate_mm_h,
            "in (0, 10]",
        )?;
        require(
            (0.2..=2.0).contains(&self.terminal_velocity_m_s),
            "terminal velocity (m/s)",
            self.terminal_velocity_m_s,
            "in [0.2, 2]",
        )
    }
}

pub(crate) fn apply(
    cloud: &PointCloud,
    params: &SnowParams,
    sensor: &Sensor,
    rng: &mut Rng,
    out: &mut Output,
) {
    match params.model {
        SnowModel::Lisa => {
            let flakes = Particles::snow(params.equivalent_rain_rate());
            rain::apply_particles(cloud, flakes, sensor, rng, out);
        }
        SnowModel::Geometric => {
            let snowfall = Snowfall::new(params, sensor);
            geometric(cloud, &snowfall, sensor, rng, out);
        }
    }
}

/// E[D^k] in mm^k of an exponential diameter of slope `lambda` (1/mm) capped at `cap`:
/// k! / lambda^k P(k + 1, lambda cap) / P(1, lambda cap), P the regularised lower
/// incomplete gamma function.
fn capped_moment(k: i32, lambda: f64, cap: f64) -> f64 {
    let x = lambda * cap;
    let lower_gamma = |k: i32| {
        let (mut term, mut sum) = (1.0, 1.0);
        for i in 1..=k {
            term *= x / i as f64;
            sum += term;
        }
        1.0 - (-x).exp() * sum
    };
    let factorial: f64 = (1..=k).map(|i| i as f64).product();
    factorial / lambda.powi(k) * lower_gamma(k) / lower_gamma(0)
}

/// A scan's snowfall as the beam planes see it.
struct Snowfall {
    /// Slope of the flake diameters, 1/mm.
    lambda: f64,
    /// Flakes whose sphere a beam plane cuts, per m^2 of the plane.
    per_area: f64,
    /// Mean chord of those cuts, m.
    mean_chord: f64,
    reflectance: f64,
    divergence: f64,
}

impl Snowfall {
    fn new(params: &SnowParams, sensor: &Sensor) -> Self {
        let lambda = Particles::snow(params.equivalent_rain_rate()).lambda;
        let moment = |k| capped_moment(k, lambda, FLAKE_CAP_MM);
        let per_volume = params.volume_occupancy() / (PI / 6.0 * moment(3) * 1e-9);
        // A plane cuts the spheres whose centres lie within D / 2 of it: the cut flakes
        // have diameters weighted by D, and a uniform offset gives a mean chord of pi/4 D.
        Self {
            lambda,
            per_area: per_volume * moment(1) * 1e-3,
            mean_chord: moment(2) / moment(1) * PI / 4.0 * 1e-3,
            reflectance: 2.0 * PI / ICE_LIDAR_RATIO,
            divergence: sensor.divergence,
        }
    }

    /// The chord of a flake the plane cuts, m; `chord_weighted` draws it in proportion to
    /// the chord itself (the flakes that reach the wedge by their own width).
    fn chord(&self, rng: &mut Rng, chord_weighted: bool) -> f64 {
        // Diameter weighted by D (Gamma(2)), or by D^2 when the chord weights too (Gamma(3)).
        let shape = if chord_weighted { 3 } else { 2 };
        let d_mm = loop {
            let d = (0..shape).map(|_| rng.sample::<f64, _>(Exp1)).sum::<f64>() / self.lambda;
            if d <= FLAKE_CAP_MM {
                break d;
            }
        };
        // Offset u through the sphere (in radii): uniform, or weighted by sqrt(1 - u^2).
        let u = if chord_weighted {
            loop {
                let (u, v): (f64, f64) = (rng.random(), rng.random());
                if u * u + v * v <= 1.0 {
                    break u;
                }
            }
        } else {
            rng.random()
        };
        d_mm * 1e-3 * (1.0 - u * u).sqrt()
    }

    /// Draws the flakes in front of a target at `r0`, lets them occlude the wedge, and
    /// fills `s.pulses` with the echoes of the visible ones the sensor can time (not in its
    /// blind zone), nearest first. Returns the share of the beam left for the target.
    fn occlude(&self, rng: &mut Rng, r0: f64, r_min: f64, s: &mut Scratch) -> f64 {
        s.flakes.clear();
        s.pulses.clear();
        if r0 <= NEAREST_FLAKE {
            return 1.0;
        }
        let near = NEAREST_FLAKE;
        let by_beam_width = self.per_area * self.divergence * (r0 * r0 - near * near) / 2.0;
        let by_flake_width = self.per_area * self.mean_chord * (r0 - near);
        for _ in 0..poisson(rng, by_beam_width) {
            let r = (near * near + rng.random::<f64>() * (r0 * r0 - near * near)).sqrt();
            s.flakes.push((r, self.chord(rng, false)));
        }
        for _ in 0..poisson(rng, by_flake_width) {
            let r = near + rng.random::<f64>() * (r0 - near);
            s.flakes.push((r, self.chord(rng, true)));
        }
        s.flakes.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        // The wedge in units of its own width at each range: [-1/2, 1/2].
        s.visible.clear();
        s.visible.push((-0.5, 0.5));
        for &(r, chord) in &s.flakes {
            let width = self.divergence * r;
            let centre = (rng.random::<f64>() - 0.5) * (width + chord);
            let share = cover(
                &mut s.visible,
                (centre - chord / 2.0) / width,
                (centre + chord / 2.0) / width,
            );
            if share > 0.0 && r >= r_min {
                s.pulses.push((r, self.reflectance * share / (r * r)));
            }
        }
        s.visible.iter().map(|(a, b)| b - a).sum()
    }
}

/// Buffers reused from beam to beam.
#[derive(Default)]
struct Scratch {
    /// (range, chord) of the flakes in front of the target.
    flakes: Vec<(f64, f64)>,
    /// The parts of the wedge not yet occluded, sorted.
    visible: Vec<(f64, f64)>,
    /// (range, amplitude) of the echoes, nearest first.
    pulses: Vec<(f64, f64)>,
}

/// Removes [lo, hi] from the sorted, disjoint `visible` intervals; returns the length removed.
fn cover(visible: &mut Vec<(f64, f64)>, lo: f64, hi: f64) -> f64 {
    let mut removed = 0.0;
    let mut k = 0;
    while k < visible.len() {
        let (a, b) = visible[k];
        let (x, y) = (a.max(lo), b.min(hi));
        if x >= y {
            k += 1;
            continue;
        }
        removed += y - x;
        match (a < x, y < b) {
            (true, true) => {
                visible[k] = (a, x);
                visible.insert(k + 1, (y, b));
                k += 2;
            }
            (true, false) => {
                visible[k] = (a, x);
                k += 1;
            }
            (false, true) => {
                visible[k] = (y, b);
                k += 1;
            }
            (false, false) => {
                visible.remove(k);
            }
        }
    }
    removed
}

/// Length of the pulse on the range axis, c tau_H, m.
fn pulse_length() -> f64 {
    SPEED_OF_LIGHT * PULSE_HALF_POWER_WIDTH
}

/// The power the `pulses` (range, amplitude) deliver where the sensor would report range
/// `at`: a pulse from range r_j peaks at r_j and lasts one pulse length.
fn waveform(pulses: &[(f64, f64)], at: f64) -> f64 {
    let l = pulse_length();
    pulses
        .iter()
        .map(|&(r, a)| {
            let t = at - r + l / 2.0;
            if (0.0..l).contains(&t) {
                a * (PI * t / l).sin().powi(2)
            } else {
                0.0
            }
        })
        .sum()
}

/// The strongest peak of the waveform the `pulses` (range, amplitude; sorted by range)
/// make: (the range it reports, its power). A pulse from range r_j peaks where the sensor
/// reports r_j; pulses nearer together than a pulse length overlap and add.
fn strongest_echo(pulses: &[(f64, f64)]) -> (f64, f64) {
    let l = pulse_length();
    let mut best = (0.0, 0.0);
    let mut start = 0;
    while start < pulses.len() {
        let mut end = start + 1;
        while end < pulses.len() && pulses[end].0 - pulses[end - 1].0 < l {
            end += 1;
        }
        let cluster = &pulses[start..end];
        start = end;
        // The sum can at most reach the sum of the amplitudes.
        if cluster.iter().map(|p| p.1).sum::<f64>() <= best.1 {
            continue;
        }
        // Every pulse rises before its peak and falls after: the sum peaks between the
        // first and the last pulse's peaks. Try each peak and a grid between.
        let (first, last) = (cluster[0].0, cluster[cluster.len() - 1].0);
        let steps = ((last - first) / WAVEFORM_STEP) as usize;
        let grid = (1..=steps).map(|k| first + k as f64 * WAVEFORM_STEP);
        for at in cluster.iter().map(|p| p.0).chain(grid) {
            let power = waveform(cluster, at);
            if power > best.1 {
                best = (at, power);
            }
        }
    }
    best
}

fn geometric(
    cloud: &PointCloud,
    snowfall: &Snowfall,
    sensor: &Sensor,
    rng: &mut Rng,
    out: &mut Output,
) {
    let detection = sensor.detection_power();
    let mut scratch = Scratch::default();
    for (i, p) in cloud.points.iter().enumerate() {
        let r0 = p.range() as f64;
        let clear = sensor.effective_reflectance(p.intensity, r0) / (r0 * r0);
        let share = snowfall.occlude(rng, r0, sensor.r_min, &mut scratch);
        scratch.pulses.push((r0, clear * share));
        let (range, power) = strongest_echo(&scratch.pulses);
        if power < detection {
            continue;
        }
        if (range - r0).abs() <= SAME_TARGET {
            let intensity = (p.intensity as f64 * (power / clear)) as f32;
            out.push(Point { intensity, ..*p }, LABEL_SCENE, i);
        } else {
            out.push_along(p, r0, range, power * range * range, LABEL_WEATHER, i);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weather::test_scans::{assert_same_direction, beams, ranges};
    use crate::weather::{Degraded, Weather, apply as degrade};

    fn snow(params: SnowParams, cloud: &PointCloud, seed: u64) -> Degraded {
        degrade(cloud, &Weather::Snow(params), &Sensor::hdl64(), seed).unwrap()
    }

    fn with_model(severity: Severity, model: SnowModel) -> SnowParams {
        SnowParams {
            model,
            ..SnowParams::preset(severity)
        }
    }

    /// A street-like mix: dark and bright targets at every range.
    fn street() -> PointCloud {
        let mut cloud = beams(&ranges(4.0, 80.0, 0.005), 0.0);
        for (i, p) in cloud.points.iter_mut().enumerate() {
            p.intensity = [0.0, 0.05, 0.1, 0.3, 0.6][i % 5];
        }
        cloud
    }

    #[test]
    fn equivalent_rain_rates_match_robo3d() {
        for (severity, rain) in [
            (Severity::Light, 2.24),
            (Severity::Moderate, 8.85),
            (Severity::Heavy, 34.97),
        ] {
            let r = SnowParams::preset(severity).equivalent_rain_rate();
            assert!((r - rain).abs() < 0.01, "{severity}: {r}");
        }
    }

    #[test]
    fn capped_moments_match_numerical_integration() {
        for lambda in [0.4, 1.7] {
            let density = |d: f64| (-lambda * d).exp();
            let norm = crate::weather::simpson(density, 0.0, FLAKE_CAP_MM, 4000);
            for k in 1..=3 {
                let numeric =
                    crate::weather::simpson(|d| d.powi(k) * density(d), 0.0, FLAKE_CAP_MM, 4000)
                        / norm;
                let closed = capped_moment(k, lambda, FLAKE_CAP_MM);
                assert!((closed / numeric - 1.0).abs() < 1e-6, "{lambda} {k}");
            }
        }
    }

    #[test]
    fn drawn_chords_have_the_computed_mean() {
        let snowfall = Snowfall::new(&SnowParams::preset(Severity::Heavy), &Sensor::hdl64());
        let mut rng = <Rng as rand::SeedableRng>::seed_from_u64(3);
        let n = 50_000;
        let mean = (0..n).map(|_| snowfall.chord(&mut rng, false)).sum::<f64>() / n as f64;
        assert!((mean / snowfall.mean_chord - 1.0).abs() < 0.02, "{mean}");
    }

    #[test]
    fn covering_removes_each_part_of_the_wedge_once() {
        let mut visible = vec![(-0.5, 0.5)];
        assert!((cover(&mut visible, -0.1, 0.1) - 0.2).abs() < 1e-12);
        assert_eq!(visible, vec![(-0.5, -0.1), (0.1, 0.5)]);
        assert!((cover(&mut visible, -0.2, 0.3) - 0.3).abs() < 1e-12);
        assert!((cover(&mut visible, -1.0, 1.0) - 0.5).abs() < 1e-12);
        assert!(visible.is_empty());
    }

    #[test]
    fn strongest_echo_matches_a_fine_waveform() {
        let cases: [&[(f64, f64)]; 4] = [
            &[(30.0, 1.0)],
            &[(3.0, 0.5), (40.0, 0.4)],
            &[(10.0, 0.6), (11.0, 0.6), (30.0, 0.9)],
            &[(5.0, 0.2), (6.5, 0.3), (7.5, 0.25)],
        ];
        for pulses in cases {
            let (range, power) = strongest_echo(pulses);
            let fine = (0..100_000)
                .map(|k| k as f64 * 1e-3)
                .map(|at| (at, waveform(pulses, at)))
                .fold((0.0, 0.0), |best, x| if x.1 > best.1 { x } else { best });
            assert!(
                power <= fine.1 + 1e-9 && power > 0.995 * fine.1,
                "{pulses:?}"
            );
            assert!(
                (range - fine.0).abs() < 0.1,
                "{pulses:?}: {range} vs {}",
                fine.0
            );
        }
    }

    #[test]
    fn moved_share_grows_with_snowfall_in_both_models() {
        let cloud = street();
        for model in [SnowModel::Geometric, SnowModel::Lisa] {
            let shares: Vec<f64> = Severity::ALL
                .into_iter()
                .map(|severity| {
                    let out = snow(with_model(severity, model), &cloud, 8);
                    let moved = out.labels.iter().filter(|&&l| l == LABEL_WEATHER).count();
                    moved as f64 / cloud.points.len() as f64
                })
                .collect();
            assert!(
                shares[0] < shares[1] && shares[1] < shares[2],
                "{model:?}: {shares:?}"
            );
            assert!(shares[2] > 0.005, "{model:?}: {shares:?}");
        }
    }

    #[test]
    fn snow_moves_returns_only_towards_the_sensor_and_never_turns_them() {
        let cloud = street();
        for model in [SnowModel::Geometric, SnowModel::Lisa] {
            let out = snow(with_model(Severity::Heavy, model), &cloud, 1);
            for ((q, &label), &s) in out.cloud.points.iter().zip(&out.labels).zip(&out.source) {
                let p = cloud.points[s as usize];
                let (rq, rp) = (q.range(), p.range());
                if label == LABEL_WEATHER {
                    assert!(rq < rp, "{model:?}: {rq} from {rp}");
                } else {
                    assert!((rq - rp).abs() < 0.05, "{model:?}: {rq} from {rp}");
                }
                assert_same_direction(q, &p);
            }
        }
    }

    #[test]
    fn lost_weak_returns_grow_with_range() {
        // A weak target is lost when its echo drowns below the floor behind the flakes,
        // or when a flake's echo outshines it.
        let lost_shares = |range: f64| {
            let cloud = beams(&vec![range; 20_000], 0.0);
            let out = snow(SnowParams::preset(Severity::Heavy), &cloud, 6);
            let n = cloud.points.len() as f64;
            let kept = out.labels.iter().filter(|&&l| l == LABEL_SCENE).count() as f64;
            (1.0 - kept / n, 1.0 - out.labels.len() as f64 / n)
        };
        let [near, mid, far] = [10.0, 40.0, 80.0].map(lost_shares);
        assert!(
            near.0 < mid.0 && mid.0 < far.0 && far.0 > 0.05,
            "{near:?} {mid:?} {far:?}"
        );
        assert!(near.1 < mid.1 && mid.1 <= far.1, "{near:?} {mid:?} {far:?}");
    }

    #[test]
    fn without_flakes_every_return_is_unchanged() {
        let cloud = street();
        let sensor = Sensor::hdl64();
        let clear = Snowfall {
            per_area: 0.0,
            ..Snowfall::new(&SnowParams::preset(Severity::Heavy), &sensor)
        };
        let mut out = Output::new(&sensor, cloud.points.len());
        let mut rng = <Rng as rand::SeedableRng>::seed_from_u64(0);
        geometric(&cloud, &clear, &sensor, &mut rng, &mut out);
        assert_eq!(out.into_degraded().cloud, cloud);
    }
}
