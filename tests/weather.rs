//! Every weather kind on the real KITTI scans and on arbitrary clouds: what holds for any
//! model (WEATHER.md, "Checks"): deterministic per seed, no NaN or infinite value, no point
//! outside the sensor's range, angles unchanged where the model says so, labels that say
//! which points the weather made.

mod common;

use itdnet::lidar::points::{self, Format, Limits, Point, PointCloud};
use itdnet::weather::{
    self, Degraded, Kind, LABEL_SCENE, LABEL_WEATHER, Sensor, Severity, Weather, WeatherError,
};
use proptest::prelude::*;

fn real_clouds() -> Vec<(String, PointCloud)> {
    common::real_scans()
        .into_iter()
        .map(|(seq, frame, path)| {
            let cloud = points::read(&path, Format::KittiBin, Limits::default()).unwrap();
            (format!("{seq}/{frame}"), cloud)
        })
        .collect()
}

/// Kinds that only move points along their beam (or delete them): the angles stay.
fn keeps_angles(kind: Kind) -> bool {
    !matches!(kind, Kind::Crosstalk | Kind::MotionBlur)
}

/// Kinds whose output can hold points the weather made.
fn makes_weather_points(kind: Kind) -> bool {
    matches!(kind, Kind::Fog | Kind::Rain | Kind::Snow | Kind::Crosstalk)
}

/// The invariants every degraded scan satisfies.
fn check(kind: Kind, clean: &PointCloud, out: &Degraded, sensor: &Sensor, what: &str) {
    let n = out.cloud.points.len();
    assert_eq!(out.labels.len(), n, "{what}");
    assert_eq!(out.source.len(), n, "{what}");
    // One beam gives at most one return, reported in the clean scan's order.
    assert!(out.source.windows(2).all(|w| w[0] < w[1]), "{what}");
    for ((q, &label), &s) in out.cloud.points.iter().zip(&out.labels).zip(&out.source) {
        let p = clean.points[s as usize];
        for v in [q.x, q.y, q.z, q.intensity] {
            assert!(v.is_finite(), "{what}: {q:?}");
        }
        assert!((0.0..=1.0).contains(&q.intensity), "{what}: {q:?}");
        let r = q.range() as f64;
        assert!(r >= sensor.r_min && r <= sensor.r_max, "{what}: {r} m");
        assert!(label == LABEL_SCENE || label == LABEL_WEATHER, "{what}");
        if label == LABEL_WEATHER {
            assert!(makes_weather_points(kind), "{what}");
        }
        if keeps_angles(kind) {
            let (rq, rp) = (q.range(), p.range());
            for (a, b) in [
                (q.x / rq, p.x / rp),
                (q.y / rq, p.y / rp),
                (q.z / rq, p.z / rp),
            ] {
                assert!((a - b).abs() < 1e-5, "{what}: {q:?} from {p:?}");
            }
        }
    }
}

#[test]
fn every_kind_and_severity_on_every_real_scan_keeps_the_invariants() {
    let sensor = Sensor::hdl64();
    for (name, clean) in real_clouds() {
        for kind in Kind::ALL {
            for severity in Severity::ALL {
                let what = format!("{name} {kind} {severity}");
                let weather = Weather::preset(kind, severity);
                let out = weather::apply(&clean, &weather, &sensor, 17).unwrap();
                check(kind, &clean, &out, &sensor, &what);
                assert_eq!(
                    out,
                    weather::apply(&clean, &weather, &sensor, 17).unwrap(),
                    "{what}: same seed, same scan"
                );
            }
        }
    }
}

#[test]
fn another_seed_gives_another_degradation() {
    let sensor = Sensor::hdl64();
    let (_, clean) = &real_clouds()[0];
    // Cross-sensor and wet ground draw nothing at random.
    for kind in Kind::ALL {
        if matches!(kind, Kind::CrossSensor | Kind::WetGround) {
            continue;
        }
        let weather = Weather::preset(kind, Severity::Heavy);
        let a = weather::apply(clean, &weather, &sensor, 1).unwrap();
        let b = weather::apply(clean, &weather, &sensor, 2).unwrap();
        assert_ne!(a, b, "{kind}");
    }
}

/// What the weather does to a real scan, in shares of its points.
fn shares(clean: &PointCloud, weather: &Weather) -> (f64, f64) {
    let out = weather::apply(clean, weather, &Sensor::hdl64(), 5).unwrap();
    let n = clean.points.len() as f64;
    let moved = out.labels.iter().filter(|&&l| l == LABEL_WEATHER).count() as f64;
    (moved / n, 1.0 - out.labels.len() as f64 / n)
}

#[test]
fn heavier_weather_degrades_real_scans_more() {
    for (name, clean) in real_clouds() {
        for kind in [Kind::Fog, Kind::Rain, Kind::Snow] {
            let [light, moderate, heavy] =
                Severity::ALL.map(|s| shares(&clean, &Weather::preset(kind, s)).0);
            assert!(
                light < moderate && moderate < heavy,
                "{name} {kind}: weather points {light} {moderate} {heavy}"
            );
        }
        let [light, moderate, heavy] =
            Severity::ALL.map(|s| shares(&clean, &Weather::preset(Kind::WetGround, s)).1);
        assert!(
            light < moderate && moderate <= heavy && heavy > 0.01,
            "{name} wet ground: lost {light} {moderate} {heavy}"
        );
    }
}

#[test]
fn heavy_fog_drowns_all_far_returns_of_a_real_scan_even_the_zero_reflectance_ones() {
    let (_, clean) = &real_clouds()[0];
    let fog = Weather::preset(Kind::Fog, Severity::Heavy);
    let sensor = Sensor::hdl64();
    let out = weather::apply(clean, &fog, &sensor, 0).unwrap();
    // Fog deletes nothing; the returns from the car itself (within r_min) are not reported.
    let in_range = clean
        .points
        .iter()
        .filter(|p| p.range() as f64 >= sensor.r_min)
        .count();
    assert_eq!(out.cloud.points.len(), in_range);
    let far_kept = out
        .source
        .iter()
        .zip(&out.labels)
        .filter(|&(&s, &l)| l == LABEL_SCENE && clean.points[s as usize].range() > 40.0)
        .count();
    assert_eq!(far_kept, 0, "the heavy fog's cut-off is 36 m");
}

#[test]
fn cross_sensor_on_a_real_scan_keeps_an_eighth_of_it_at_heavy() {
    // 16 of 64 rings, every other point: 1/8 (rings differ in size by a few percent).
    for (name, clean) in real_clouds() {
        let weather = Weather::preset(Kind::CrossSensor, Severity::Heavy);
        let out = weather::apply(&clean, &weather, &Sensor::hdl64(), 0).unwrap();
        let share = out.cloud.points.len() as f64 / clean.points.len() as f64;
        assert!((share - 0.125).abs() < 0.02, "{name}: {share}");
    }
}

fn arbitrary_cloud() -> impl Strategy<Value = PointCloud> {
    let point = (
        -3.2f64..3.2,
        -0.5f64..0.1,
        0.5f64..150.0,
        prop_oneof![Just(0.0f32), 0.0f32..=1.0],
    )
        .prop_map(|(yaw, pitch, r, intensity)| Point {
            x: (r * pitch.cos() * yaw.cos()) as f32,
            y: (r * pitch.cos() * yaw.sin()) as f32,
            z: (r * pitch.sin()) as f32,
            intensity,
        });
    proptest::collection::vec(point, 1..400).prop_map(PointCloud::new)
}

fn arbitrary_weather() -> impl Strategy<Value = Weather> {
    let kind = proptest::sample::select(Kind::ALL.to_vec());
    let severity = proptest::sample::select(Severity::ALL.to_vec());
    (kind, severity).prop_map(|(k, s)| Weather::preset(k, s))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn any_cloud_under_any_weather_keeps_the_invariants(
        cloud in arbitrary_cloud(),
        weather in arbitrary_weather(),
        seed in any::<u64>(),
    ) {
        let sensor = Sensor::hdl64();
        match weather::apply(&cloud, &weather, &sensor, seed) {
            Ok(out) => {
                check(weather.kind(), &cloud, &out, &sensor, &format!("{weather:?}"));
                prop_assert_eq!(out, weather::apply(&cloud, &weather, &sensor, seed).unwrap());
            }
            // Clouds in random order are not ring-ordered scans.
            Err(WeatherError::NotRingOrdered { .. }) => {}
            Err(e) => prop_assert!(false, "{e}"),
        }
    }

    #[test]
    fn explicit_physical_parameters_keep_the_invariants(
        cloud in arbitrary_cloud(),
        alpha in 0.0f64..0.3,
        beta in 0.0f64..0.3,
        rain in 0.1f64..200.0,
        snowfall in 0.05f64..10.0,
        velocity in 0.2f64..2.0,
        seed in any::<u64>(),
    ) {
        let sensor = Sensor::hdl64();
        let fog = Weather::Fog(weather::FogParams { alpha, beta });
        let rain = Weather::Rain(weather::RainParams { rate_mm_h: rain });
        for model in [weather::SnowModel::Geometric, weather::SnowModel::Lisa] {
            let snow = Weather::Snow(weather::SnowParams {
                rate_mm_h: snowfall,
                terminal_velocity_m_s: velocity,
                model,
            });
            let out = weather::apply(&cloud, &snow, &sensor, seed).unwrap();
            check(Kind::Snow, &cloud, &out, &sensor, &format!("{snow:?}"));
        }
        for w in [fog, rain] {
            let out = weather::apply(&cloud, &w, &sensor, seed).unwrap();
            check(w.kind(), &cloud, &out, &sensor, &format!("{w:?}"));
        }
    }
}
