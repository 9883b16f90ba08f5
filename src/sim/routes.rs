//! Routes: the runs a world is driven along, and the road centrelines they define.
//!
//! `kitti` drives the real poses of a KITTI sequence (its roads are where the car drove);
//! `apollo` and `boreas` drive designed routes: legs of straights and arcs, with a lane
//! offset, a speed profile and a start time of their own for each run.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use crate::fsutil::IoError;
use crate::lidar::pose::{self, Pose};

use super::SimError;
use super::geometry::V3;
use super::road::Centreline;
use super::world::Style;

/// The farthest a trajectory may reach from its start, metres: the world's fields are 1 m
/// rasters over the route (KITTI 01, the largest, reaches 2.2 km).
const MAX_SPAN: f64 = 20_000.0;

/// KITTI's LiDAR is 1.73 m above the road.
pub const KITTI_MOUNT_HEIGHT: f64 = 1.73;

/// One drive through a world, written as one sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    /// The sequence name it is written under (`00`, `07`).
    pub name: String,
    /// LiDAR poses (sensor to world), one per frame.
    pub poses: Vec<Pose>,
    /// Timestamps from the run's start, seconds.
    pub times: Vec<f64>,
    /// When the run starts on the world's clock, seconds: parked cars and people change
    /// with this clock, so runs on other days see other ones.
    pub start: f64,
    /// The `calib.txt` to write; its `Tr` maps the LiDAR to the camera frame of `poses.txt`.
    pub calib: String,
}

/// The ground truth a route's protocol asks for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Protocol {
    /// Within each run: earlier frames within `radius` metres, the `skip` most recent
    /// frames (at stride 1) excluded. KITTI: 5 m, 50 frames.
    Revisits {
        /// Metres.
        radius: f64,
        /// Source frames.
        skip: usize,
    },
    /// Every other run's frames against run 0 (the database), within `radius` metres.
    AgainstDatabase {
        /// Metres.
        radius: f64,
    },
}

/// A world's roads and the runs through it.
#[derive(Clone, Debug, PartialEq)]
pub struct Route {
    /// The style of its world.
    pub style: Style,
    /// Road centrelines.
    pub roads: Vec<Centreline>,
    /// The runs.
    pub runs: Vec<Run>,
    /// Which ground truth to write.
    pub protocol: Protocol,
}

/// `calib.txt` for the designed routes: no camera exists, so every matrix is the identity
/// and `poses.txt` holds the LiDAR poses themselves.
const IDENTITY_CALIB: &str = "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP1: 1 0 0 0 0 1 0 0 0 0 1 0\n\
P2: 1 0 0 0 0 1 0 0 0 0 1 0\nP3: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n";

/// The twin of KITTI sequence `seq` from the real poses under `kitti/sequences/seq`.
pub fn kitti(kitti: &Path, seq: &str) -> Result<Route, SimError> {
    let dir = kitti.join("sequences").join(seq);
    let poses = pose::read_kitti_sequence(&dir)?;
    let times_path = dir.join("times.txt");
    let text = read(&times_path)?;
    let times = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            l.trim().parse::<f64>().map_err(|_| SimError::Input {
                path: times_path.clone(),
                reason: format!("line {}: '{}' is not a number", i + 1, l.trim()),
            })
        })
        .collect::<Result<Vec<f64>, _>>()?;
    if times.len() != poses.len() || poses.is_empty() {
        return Err(SimError::Input {
            path: dir.clone(),
            reason: format!("{} poses but {} times", poses.len(), times.len()),
        });
    }
    let calib = read(&dir.join("calib.txt"))?;
    let points: Vec<V3> = poses
        .iter()
        .map(|p| pose::translation(p) - p.fixed_view::<3, 3>(0, 0) * V3::z() * KITTI_MOUNT_HEIGHT)
        .collect();
    let span = points
        .iter()
        .fold(0.0f64, |m, p| m.max((p - points[0]).xy().norm()));
    if span > MAX_SPAN {
        return Err(SimError::Input {
            path: dir.join("poses.txt"),
            reason: format!(
                "the trajectory reaches {span:.0} m from its start; at most {MAX_SPAN} m (the world's fields are rasters over it)"
            ),
        });
    }
    let speeds = speeds(&points, &times);
    let start = seq.parse::<f64>().unwrap_or(0.0) * 86_400.0;
    Ok(Route {
        style: Style::kitti(),
        roads: vec![Centreline { points, speeds }],
        runs: vec![Run {
            name: seq.to_owned(),
            poses,
            times,
            start,
            calib,
        }],
        protocol: Protocol::Revisits {
            radius: 5.0,
            skip: 50,
        },
    })
}

fn read(path: &Path) -> Result<String, SimError> {
    Ok(std::fs::read_to_string(path).map_err(IoError::at(path))?)
}

/// Speeds at each point, from the distance covered over +-5 frames (one frame's
/// displacement is noisy when the car stands still).
fn speeds(points: &[V3], times: &[f64]) -> Vec<f64> {
    let n = points.len();
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(5), (i + 5).min(n - 1));
            let dt = times[b] - times[a];
            if dt > 0.0 {
                (points[b] - points[a]).norm() / dt
            } else {
                0.0
            }
        })
        .collect()
}

/// A piece of a designed route: `length` metres turning by `turn` degrees (left
/// positive) at `speed` metres per second.
#[derive(Clone, Copy, Debug)]
struct Leg {
    length: f64,
    turn: f64,
    speed: f64,
}

const fn leg(length: f64, turn: f64, speed: f64) -> Leg {
    Leg {
        length,
        turn,
        speed,
    }
}

/// Spacing of a designed centreline's points.
const STEP: f64 = 0.5;

/// A designed road: points every 0.5 m with their speeds, over gently rolling terrain.
fn design(legs: &[Leg]) -> Centreline {
    let (mut x, mut y, mut heading, mut s) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut line = Centreline::default();
    for l in legs {
        let steps = (l.length / STEP).round() as usize;
        let turn = l.turn.to_radians() / steps as f64;
        for _ in 0..steps {
            let z = 3.0 * (s / 350.0).sin() + 1.5 * (s / 130.0 + 1.0).sin();
            line.points.push(V3::new(x, y, z));
            line.speeds.push(l.speed);
            heading += 0.5 * turn;
            x += STEP * heading.cos();
            y += STEP * heading.sin();
            heading += 0.5 * turn;
            s += STEP;
        }
    }
    line
}

/// How a run drives a designed road.
struct Drive {
    name: &'static str,
    /// Driving from the road's end to its start.
    reverse: bool,
    /// Lane offset to the right of the driving direction, metres.
    lane: f64,
    /// Speed as a share of the road's.
    pace: f64,
    /// Start on the world clock, seconds.
    start: f64,
}

/// Drives `road` at 10 Hz: a pose every 0.1 s, in the lane, pitched with the slope.
fn drive(road: &Centreline, how: &Drive, mount_height: f64) -> Run {
    let n = road.points.len();
    let at = |s: f64| {
        let u = (s / STEP).clamp(0.0, (n - 1) as f64);
        let i = (u.floor() as usize).min(n - 2);
        let f = u - i as f64;
        let p = road.points[i] + (road.points[i + 1] - road.points[i]) * f;
        (
            p,
            (road.points[i + 1] - road.points[i]).normalize(),
            road.speeds[i],
        )
    };
    let length = (n - 1) as f64 * STEP;
    let (mut s, mut t) = (0.0, 0.0);
    let mut run = Run {
        name: how.name.to_owned(),
        poses: Vec::new(),
        times: Vec::new(),
        start: how.start,
        calib: IDENTITY_CALIB.to_owned(),
    };
    while s <= length {
        let along = if how.reverse { length - s } else { s };
        let (p, tangent, speed) = at(along);
        let forward = if how.reverse { -tangent } else { tangent };
        let left = Vector3::z().cross(&forward).normalize();
        let up = forward.cross(&left);
        // A gentle weave within the lane, so that no two runs share a pose.
        let lateral = -how.lane + 0.4 * (s / 90.0 + how.start).sin();
        let position = p + left * lateral + up * mount_height;
        let mut pose = Pose::identity();
        pose.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::from_columns(&[forward, left, up]));
        pose.fixed_view_mut::<3, 1>(0, 3).copy_from(&position);
        run.poses.push(pose);
        run.times.push(t);
        s += speed * how.pace * 0.1;
        t += 0.1;
    }
    run
}

const DAY: f64 = 86_400.0;

/// Suburban streets, then a highway and back: one route driven twice on other days, a
/// database run (`00`) and a query run (`01`), 5 m ground truth.
pub fn apollo(mount_height: f64) -> Route {
    let road = design(&[
        leg(320.0, 0.0, 11.0),
        leg(25.0, 90.0, 7.0),
        leg(260.0, 0.0, 11.0),
        leg(25.0, -90.0, 7.0),
        leg(380.0, 0.0, 12.0),
        leg(200.0, 30.0, 12.0),
        leg(150.0, 45.0, 16.0),
        leg(700.0, 0.0, 27.0),
        leg(500.0, -25.0, 27.0),
        leg(400.0, 0.0, 27.0),
        leg(150.0, -50.0, 14.0),
        leg(300.0, 0.0, 11.0),
        leg(25.0, -90.0, 7.0),
        leg(250.0, 0.0, 11.0),
    ]);
    let runs = [
        Drive {
            name: "00",
            reverse: false,
            lane: 1.8,
            pace: 1.0,
            start: 0.0,
        },
        Drive {
            name: "01",
            reverse: false,
            lane: 1.8,
            pace: 0.87,
            start: 9.0 * DAY + 3600.0,
        },
    ];
    Route {
        style: Style::apollo(),
        runs: runs.iter().map(|d| drive(&road, d, mount_height)).collect(),
        roads: vec![road],
        protocol: Protocol::AgainstDatabase { radius: 5.0 },
    }
}

/// A city route driven forward as the database (`00`), forward again (`01`, the easy
/// queries) and in reverse (`02`, with `01` the hard queries), 15 m ground truth.
pub fn boreas(mount_height: f64) -> Route {
    let road = design(&[
        leg(400.0, 0.0, 12.0),
        leg(25.0, 90.0, 7.0),
        leg(300.0, 0.0, 12.0),
        leg(25.0, -90.0, 7.0),
        leg(450.0, 0.0, 13.0),
        leg(25.0, -90.0, 7.0),
        leg(250.0, 0.0, 11.0),
        leg(25.0, 90.0, 7.0),
        leg(350.0, 0.0, 12.0),
    ]);
    let runs = [
        Drive {
            name: "00",
            reverse: false,
            lane: 1.8,
            pace: 1.0,
            start: 0.0,
        },
        Drive {
            name: "01",
            reverse: false,
            lane: 1.8,
            pace: 0.9,
            start: 30.0 * DAY,
        },
        Drive {
            name: "02",
            reverse: true,
            lane: 1.8,
            pace: 0.95,
            start: 31.0 * DAY,
        },
    ];
    Route {
        style: Style::boreas(),
        runs: runs.iter().map(|d| drive(&road, d, mount_height)).collect(),
        roads: vec![road],
        protocol: Protocol::AgainstDatabase { radius: 15.0 },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn designed_legs_turn_by_their_angle() {
        let road = design(&[
            leg(100.0, 0.0, 10.0),
            leg(50.0, 90.0, 10.0),
            leg(100.0, 0.0, 10.0),
        ]);
        let n = road.points.len();
        let end = (road.points[n - 1] - road.points[n - 2]).xy().normalize();
        assert!(
            (end - nalgebra::Vector2::new(0.0, 1.0)).norm() < 1e-6,
            "{end}"
        );
        assert_eq!(n, 500);
    }

    #[test]
    fn reverse_run_drives_the_other_way_on_the_other_side() {
        let route = boreas(2.0);
        let (forward, reverse) = (&route.runs[0], &route.runs[2]);
        let heading = |p: &Pose| p.fixed_view::<3, 1>(0, 0).into_owned();
        assert!(heading(&forward.poses[0]).dot(&heading(reverse.poses.last().unwrap())) < -0.99);
        // Start of the forward run and end of the reverse run: two lanes apart.
        let gap = pose::distance(&forward.poses[0], reverse.poses.last().unwrap());
        assert!((2.5..5.0).contains(&gap), "{gap}");
        assert!((pose::translation(&forward.poses[0]).z - 2.0 - road_z(0.0)).abs() < 0.05);
    }

    fn road_z(s: f64) -> f64 {
        3.0 * (s / 350.0).sin() + 1.5 * (s / 130.0 + 1.0).sin()
    }
}
