//! A map's own match threshold (`place::calibrate`): calibrated on its revisits at the
//! precision asked, refused where too few revisits or no threshold gets there, and then
//! the threshold its queries are decided by.

mod common;

use itdnet::descriptor::Rank;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, mpsc};

use itdnet::map::{Calibration, MapSpec, Maps, Scan, lock};
use itdnet::place::calibrate::{Calibrating, calibrate};
use itdnet::place::query::answer;
use itdnet::progress::Progress;
use itdnet::server::error::ApiError;
use itdnet::server::maps::MapService;

/// A descriptor whose key is its whole descriptor and whose distance is the index's.
struct Keys;

impl Rank for Keys {
    fn name(&self) -> &'static str {
        "keys"
    }

    fn threshold(&self) -> f32 {
        0.5
    }
}

/// A unit key that points at `angle` radians in the first two of four dimensions.
fn key(angle: f64) -> Vec<f32> {
    vec![angle.cos() as f32, angle.sin() as f32, 0.0, 0.0]
}

/// A drive along x past 20 places 10 m apart (frames 0-19), then past them again 1 m aside
/// (frames 20-39): each scan's key is its place's, turned a little more on the second pass
/// (0.001 (1 + place) radians), so every scan's nearest is its revisit. Scans `wrong` were
/// taken 100 m away, where nothing else was, with the key of their place's first pass.
fn drive(wrong: &[u32]) -> Vec<Scan> {
    (0..40u32)
        .map(|i| {
            let (place, pass) = (i % 20, i / 20);
            let moved = wrong.contains(&i);
            let turn = if moved { 0 } else { pass * (1 + place) };
            let angle = 0.07 * f64::from(place) + 0.001 * f64::from(turn);
            let mut scan = common::numbered_scan(i as usize, key(angle), None);
            scan.place.pose = [0.0; 16];
            scan.place.pose[3] = 10.0 * f64::from(place);
            scan.place.pose[7] = if moved { 100.0 } else { f64::from(pass) };
            scan
        })
        .collect()
}

/// [`Keys`], whose calibration, once it has read the map, says so on `entered` and
/// waits for a word on `go`: a calibration held while it runs.
struct Held {
    entered: mpsc::Sender<()>,
    go: Mutex<mpsc::Receiver<()>>,
    waited: AtomicBool,
}

impl Rank for Held {
    fn name(&self) -> &'static str {
        "keys"
    }

    fn threshold(&self) -> f32 {
        0.5
    }

    // Asked once before the first search, with the maps unlocked.
    fn rerank_depth(&self) -> usize {
        if !self.waited.swap(true, Ordering::Relaxed) {
            self.entered.send(()).unwrap();
            lock(&self.go).recv().unwrap();
        }
        0
    }
}

fn map_of(scans: &[Scan]) -> (tempfile::TempDir, Mutex<Maps>) {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    maps.ensure_map("m", &MapSpec::exact("keys", 4)).unwrap();
    maps.add("m", scans).unwrap();
    (dir, Mutex::new(maps))
}

fn quiet(_: Progress) {}

/// A calibration never told to stop.
static GO: AtomicBool = AtomicBool::new(false);

fn asked(precision: f64) -> Calibrating {
    Calibrating {
        precision,
        radius_m: 5.0,
        exclude_recent: 5,
    }
}

/// The calibration's threshold is the distance between unit keys `radians` apart.
fn assert_threshold_at(calibration: &Calibration, radians: f64) {
    let distance = 1.0 - radians.cos();
    assert!(
        (f64::from(calibration.threshold) - distance).abs() < 1e-6,
        "{calibration:?}"
    );
}

#[test]
fn a_map_whose_scans_all_find_their_revisit_is_calibrated_at_its_farthest_revisit() {
    let (_dir, maps) = map_of(&drive(&[]));
    let calibration = calibrate(&maps, "m", &Keys, &asked(0.95), &quiet, &GO).unwrap();
    // Both passes have a revisit in the other: 40 revisits, all found.
    assert_eq!((calibration.revisits, calibration.recall), (40, 1.0));
    // The farthest revisit: place 19's two passes, 0.001 * 20 radians apart.
    assert_threshold_at(&calibration, 0.001 * 20.0);
}

#[test]
fn wrong_nearest_places_cost_precision_and_a_precision_out_of_reach_is_refused() {
    // Scans 38 and 39 look exactly like places 18 and 19 but were taken elsewhere: four
    // wrong answers (18 <-> 38, 19 <-> 39) at distance 0, accepted first at any threshold,
    // and 36 revisits left (places 0-17), all found.
    let (_dir, maps) = map_of(&drive(&[38, 39]));
    let calibration = calibrate(&maps, "m", &Keys, &asked(0.9), &quiet, &GO).unwrap();
    assert_eq!((calibration.revisits, calibration.recall), (36, 1.0));
    // Precision 36 / 40 = 0.9 once every revisit is accepted: at place 17's revisit.
    assert_threshold_at(&calibration, 0.001 * 18.0);
    let err = calibrate(&maps, "m", &Keys, &asked(0.95), &quiet, &GO).unwrap_err();
    assert!(
        err.to_string().contains(
            "no threshold keeps a precision of 0.95 over its 40 scans (36 with a revisit)"
        ),
        "{err}"
    );
}

#[test]
fn a_revisit_answered_wrongly_counts_against_the_recall() {
    // Scan 38 was taken at place 0 but looks like place 18: a scan with a revisit (0 and
    // 20) answered wrongly (18), and scan 18, its look-alike, answered wrongly (38) too.
    let mut scans = drive(&[]);
    scans[38].place.pose[3] = 0.0;
    let (_dir, maps) = map_of(&scans);
    let calibration = calibrate(&maps, "m", &Keys, &asked(0.95), &quiet, &GO).unwrap();
    // 38 of 40 answers right once all are accepted (precision 0.95), of 39 with a revisit.
    assert_eq!(calibration.revisits, 39);
    assert!(
        (calibration.recall - 38.0 / 39.0).abs() < 1e-12,
        "{calibration:?}"
    );
}

#[test]
fn a_scans_own_recent_frames_are_no_revisit() {
    // A vehicle standing still: 12 scans of one place, one frame apart.
    let still: Vec<Scan> = (0..12)
        .map(|i| common::numbered_scan(i, key(0.0), None))
        .collect();
    let (_dir, maps) = map_of(&still);
    let recent = |frames| Calibrating {
        exclude_recent: frames,
        ..asked(0.95)
    };
    let err = calibrate(&maps, "m", &Keys, &recent(11), &quiet, &GO).unwrap_err();
    assert!(
        err.to_string()
            .contains("0 of its 12 scans have a revisit in it"),
        "{err}"
    );
    // Six frames apart or more, each has one.
    let calibration = calibrate(&maps, "m", &Keys, &recent(5), &quiet, &GO).unwrap();
    assert_eq!((calibration.revisits, calibration.recall), (12, 1.0));
}

#[test]
fn a_map_with_too_few_revisits_is_refused_and_a_calibration_decides_its_queries() {
    let scans = drive(&[]);
    let (_dir, maps) = map_of(&scans[..24]);
    let err = calibrate(&maps, "m", &Keys, &asked(0.95), &quiet, &GO).unwrap_err();
    assert!(
        err.to_string()
            .contains("8 of its 24 scans have a revisit in it"),
        "{err}"
    );

    let (_dir, maps) = map_of(&scans);
    // 0.024 radians from scan 25 (place 5's second pass), its nearest: farther than any
    // revisit of the map.
    let query = key(0.07 * 5.0 + 0.03);
    let before = answer(&mut lock(&maps), "m", &Keys, &query, 1, None).unwrap();
    assert_eq!((before.threshold, before.threshold_precision), (0.5, None));
    let calibration = calibrate(&maps, "m", &Keys, &asked(0.95), &quiet, &GO).unwrap();
    let after = answer(&mut lock(&maps), "m", &Keys, &query, 1, None).unwrap();
    assert_eq!(
        (after.threshold, after.threshold_precision),
        (calibration.threshold, Some(0.95))
    );
    // A match by the descriptor's threshold, not by the map's.
    assert!(before.is_match && !after.is_match, "{before:?} {after:?}");
    // A threshold given still stands before both.
    let given = answer(&mut lock(&maps), "m", &Keys, &query, 1, Some(0.3)).unwrap();
    assert_eq!((given.threshold, given.threshold_precision), (0.3, None));
}

#[test]
fn a_radius_far_below_the_poses_scale_finds_no_revisit_and_is_refused_without_a_panic() {
    let (_dir, maps) = map_of(&drive(&[]));
    let tiny = Calibrating {
        radius_m: 1e-300,
        ..asked(0.95)
    };
    let err = calibrate(&maps, "m", &Keys, &tiny, &quiet, &GO).unwrap_err();
    assert!(
        err.to_string()
            .contains("0 of its 40 scans have a revisit in it"),
        "{err}"
    );
}

#[test]
fn a_calibration_told_to_stop_or_whose_map_is_replaced_records_nothing() {
    let (_dir, maps) = map_of(&drive(&[]));
    // Told to stop after the fifth scan's search.
    let (stop, searched) = (AtomicBool::new(false), AtomicUsize::new(0));
    let fifth = |p: Progress| {
        if matches!(p, Progress::Advance(_)) && searched.fetch_add(1, Ordering::Relaxed) == 5 {
            stop.store(true, Ordering::Relaxed);
        }
    };
    let err = calibrate(&maps, "m", &Keys, &asked(0.95), &fifth, &stop).unwrap_err();
    assert!(
        err.to_string().contains("stopped before it finished"),
        "{err}"
    );
    assert_eq!(lock(&maps).spec("m").unwrap().calibration, None);

    // Deleted and made again, with the same scans, between two searches.
    let replace = |p: Progress| {
        if matches!(p, Progress::Begin { .. }) {
            let mut maps = lock(&maps);
            maps.delete_map("m").unwrap();
            maps.ensure_map("m", &MapSpec::exact("keys", 4)).unwrap();
            maps.add("m", &drive(&[])).unwrap();
        }
    };
    let err = calibrate(&maps, "m", &Keys, &asked(0.95), &replace, &GO).unwrap_err();
    assert!(err.to_string().contains("deleted or replaced"), "{err}");
    assert_eq!(lock(&maps).spec("m").unwrap().calibration, None);
}

#[test]
fn more_recent_frames_left_out_than_a_search_can_afford_are_refused() {
    let (_dir, maps) = map_of(&drive(&[]));
    let far = Calibrating {
        exclude_recent: 1001,
        ..asked(0.95)
    };
    let err = calibrate(&maps, "m", &Keys, &far, &quiet, &GO).unwrap_err();
    assert!(err.to_string().contains("more than 1000"), "{err}");
}

/// A calibration of map `m` that the service runs, held after it read the map: released
/// by a word on the sender returned.
async fn held_calibration(
    service: &Arc<MapService>,
) -> (
    tokio::task::JoinHandle<Result<Calibration, ApiError>>,
    mpsc::Sender<()>,
) {
    let (entered, has_entered) = mpsc::channel();
    let (go, wait) = mpsc::channel();
    let held = Arc::new(Held {
        entered,
        go: Mutex::new(wait),
        waited: AtomicBool::new(false),
    });
    let running = tokio::spawn({
        let service = service.clone();
        async move { service.calibrate("m", held, asked(0.95)).await }
    });
    tokio::task::spawn_blocking(move || has_entered.recv().unwrap())
        .await
        .unwrap();
    (running, go)
}

#[tokio::test]
async fn the_service_calibrates_one_map_at_a_time_and_a_delete_stops_that_maps_calibration() {
    let (dir, maps) = map_of(&drive(&[]));
    lock(&maps)
        .ensure_map("other", &MapSpec::exact("keys", 4))
        .unwrap();
    drop(maps);
    let service = Arc::new(MapService::open(dir.path(), Arc::default()).unwrap());
    let calibration_of = |service: &MapService| {
        let specs = service.specs().into_iter();
        specs
            .filter(|(n, _)| n == "m")
            .map(|(_, spec)| spec.calibration)
            .next()
            .unwrap()
    };

    // Another calibration waits its turn; clearing another map's leaves this one running.
    let (running, go) = held_calibration(&service).await;
    let err = service
        .calibrate("m", Arc::new(Keys), asked(0.95))
        .await
        .unwrap_err();
    assert_eq!(err.status(), 409, "{err:?}");
    assert!(
        format!("{err:?}").contains("a calibration is running"),
        "{err:?}"
    );
    service.clear_calibration("other").await.unwrap();
    go.send(()).unwrap();
    let calibration = running.await.unwrap().unwrap();
    assert_eq!(calibration_of(&service), Some(calibration));

    // The next is taken; clearing its map's calibration stops it, recording nothing.
    let (running, go) = held_calibration(&service).await;
    service.clear_calibration("m").await.unwrap();
    go.send(()).unwrap();
    let err = running.await.unwrap().unwrap_err();
    assert_eq!(err.status(), 409, "{err:?}");
    assert!(
        format!("{err:?}").contains("stopped before it finished"),
        "{err:?}"
    );
    assert_eq!(calibration_of(&service), None);
    service.close();
}
