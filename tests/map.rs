//! Maps on disk: persistence round trips, idempotent adds, removal, and what a crash or
//! a damaged file leaves: the last good snapshot, or an index rebuilt from the store,
//! never a wrong answer.

mod common;

use std::path::Path;
use std::sync::Arc;

use itdnet::lidar::cloud::{Point, PointCloud};
use itdnet::map::{Calibration, Hit, IndexSpec, MapError, MapSpec, Maps, Place, Scan};

const DIM: usize = 32;

/// Scans `range` of a sequence whose keys come from `seed`: scan i is the same whatever
/// the range.
fn scans(range: std::ops::Range<usize>, seed: u64) -> Vec<Scan> {
    let keys = common::unit_vectors(range.end, DIM, seed);
    range
        .clone()
        .zip(keys[range.start * DIM..].chunks_exact(DIM))
        .map(|(i, key)| Scan {
            place: Place {
                frame_id: format!("00/{i:06}"),
                sequence: "00".into(),
                frame: i as u32,
                timestamp: i as f64 * 0.1,
                pose: std::array::from_fn(|k| if k % 5 == 0 { 1.0 } else { i as f64 }),
            },
            key: key.to_vec(),
            descriptor: None,
            cloud: None,
        })
        .collect()
}

fn queries() -> Vec<Vec<f32>> {
    common::unit_vectors(8, DIM, 99)
        .chunks_exact(DIM)
        .map(<[f32]>::to_vec)
        .collect()
}

/// Frame ids and distances of the 5 nearest scans of every query.
fn answers(maps: &mut Maps, name: &str) -> Vec<Vec<(String, f32)>> {
    queries()
        .iter()
        .map(|q| {
            maps.search(name, q, 5)
                .unwrap()
                .into_iter()
                .map(
                    |Hit {
                         place, distance, ..
                     }| (place.frame_id, distance),
                )
                .collect()
        })
        .collect()
}

/// A closed map directory with map `m` holding scans 0..n, and its answers.
fn built(dir: &Path, spec: &MapSpec, n: usize) -> Vec<Vec<(String, f32)>> {
    let mut maps = Maps::create_or_open(dir).unwrap();
    maps.ensure_map("m", spec).unwrap();
    maps.add("m", &scans(0..n, 1)).unwrap();
    let answers = answers(&mut maps, "m");
    maps.close().unwrap();
    answers
}

fn snapshot_files(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir.join("snapshots"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn exact() -> MapSpec {
    MapSpec::exact("test", DIM)
}

#[test]
fn reopened_map_gives_the_same_answers_from_its_snapshot() {
    let dir = tempfile::tempdir().unwrap();
    let before = built(dir.path(), &exact(), 300);
    assert_eq!(snapshot_files(dir.path()), ["m-1.faiss", "m.json"]);
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(maps.len("m").unwrap(), 300);
    assert_eq!(answers(&mut maps, "m"), before);
    let hit = &maps.search("m", &scans(7..8, 1)[0].key, 1).unwrap()[0];
    assert_eq!(hit.place, scans(7..8, 1)[0].place);
    assert!(hit.distance < 1e-6);
    drop(maps);
    // Nothing changed: the snapshot was used, not rebuilt.
    assert_eq!(snapshot_files(dir.path()), ["m-1.faiss", "m.json"]);
}

#[test]
fn adding_a_frame_id_again_changes_nothing_and_other_contents_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    maps.ensure_map("m", &exact()).unwrap();
    let first = maps.add("m", &scans(0..10, 1)).unwrap();
    assert_eq!((first.added, first.present), (10, 0));
    let again = maps.add("m", &scans(5..15, 1)).unwrap();
    assert_eq!((again.added, again.present), (5, 5));
    assert_eq!(maps.len("m").unwrap(), 15);
    // Same frame ids, other keys: the whole batch is refused.
    let mut other = scans(20..22, 1);
    other.extend(scans(3..4, 2));
    let err = maps.add("m", &other).unwrap_err();
    assert!(
        matches!(&err, MapError::Conflict { frame_id, .. } if frame_id == "00/000003"),
        "{err}"
    );
    assert_eq!(maps.len("m").unwrap(), 15);
    assert!(maps.search("m", &other[0].key, 1).unwrap()[0].distance > 1e-3);
}

fn removal_keeps_index_and_store_in_agreement(spec: MapSpec) {
    let dir = tempfile::tempdir().unwrap();
    let all = scans(0..300, 1);
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    maps.ensure_map("m", &spec).unwrap();
    maps.add("m", &all).unwrap();
    let gone: Vec<String> = (0..300).step_by(3).map(|i| format!("00/{i:06}")).collect();
    let gone: Vec<&str> = gone.iter().map(String::as_str).collect();
    assert_eq!(maps.remove("m", &gone).unwrap(), 100);
    assert_eq!(maps.remove("m", &gone).unwrap(), 0);
    assert_eq!(maps.len("m").unwrap(), 200);
    for scan in &all[..30] {
        let hit = &maps.search("m", &scan.key, 1).unwrap()[0];
        let removed = gone.contains(&scan.place.frame_id.as_str());
        assert_eq!(hit.place.frame_id == scan.place.frame_id, !removed);
    }
    let live = answers(&mut maps, "m");
    // Dropped without a snapshot: the next open rebuilds from the store and agrees.
    drop(maps);
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(maps.len("m").unwrap(), 200);
    assert_eq!(answers(&mut maps, "m"), live);
}

#[test]
fn removal_keeps_index_and_store_in_agreement_exact() {
    removal_keeps_index_and_store_in_agreement(exact());
}

#[test]
fn removal_keeps_index_and_store_in_agreement_ivf() {
    let index = IndexSpec::new("IVF4,Flat", "nprobe=4").unwrap();
    removal_keeps_index_and_store_in_agreement(MapSpec { index, ..exact() });
}

#[test]
fn removal_from_hnsw_which_cannot_remove_rebuilds_it() {
    let index = IndexSpec::new("HNSW16", "efSearch=64").unwrap();
    removal_keeps_index_and_store_in_agreement(MapSpec { index, ..exact() });
}

#[test]
fn an_ivf_map_is_searched_exactly_below_its_lists_and_trained_once_it_holds_enough() {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    let ivf = IndexSpec::new("IVF16,Flat", "nprobe=16").unwrap();
    maps.ensure_map(
        "ivf",
        &MapSpec {
            index: ivf.clone(),
            ..exact()
        },
    )
    .unwrap();
    // Uploads smaller than its lists fill it: exact until 16 scans, then the IVF.
    let all = scans(0..40, 1);
    for batch in all.chunks(5) {
        maps.add("ivf", batch).unwrap();
        let expected = if maps.len("ivf").unwrap() < 16 {
            IndexSpec::exact()
        } else {
            ivf.clone()
        };
        assert_eq!(maps.index_in_use("ivf").unwrap(), expected);
    }
    let gone: Vec<String> = (2..40).map(|i| format!("00/{i:06}")).collect();
    let gone: Vec<&str> = gone.iter().map(String::as_str).collect();
    assert_eq!(maps.remove("ivf", &gone).unwrap(), 38);
    // Dropped without a snapshot: the 2 scans left are rebuilt into an exact index.
    drop(maps);
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(maps.index_in_use("ivf").unwrap(), IndexSpec::exact());
    for scan in &all[..2] {
        assert_eq!(
            maps.search("ivf", &scan.key, 1).unwrap()[0].place,
            scan.place
        );
    }
}

#[test]
fn a_map_whose_index_faiss_cannot_rebuild_at_open_is_unavailable_and_the_others_serve() {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    for name in ["gone", "m"] {
        maps.ensure_map(name, &exact()).unwrap();
        maps.add(name, &scans(0..10, 2)).unwrap();
    }
    maps.close().unwrap();
    // As if a faiss upgrade dropped the stored index's factory, with no snapshot to read.
    let db = rusqlite::Connection::open(dir.path().join("store.sqlite")).unwrap();
    db.execute(
        "UPDATE maps SET factory = 'NoSuchIndex' WHERE name = 'gone'",
        [],
    )
    .unwrap();
    drop(db);
    std::fs::remove_dir_all(dir.path().join("snapshots")).unwrap();
    let mut maps = Maps::open(dir.path()).unwrap();
    let err = maps.search("gone", &queries()[0], 1).unwrap_err();
    assert!(
        matches!(err, MapError::Unavailable { .. })
            && err
                .to_string()
                .contains("could not be rebuilt from the store"),
        "{err}"
    );
    // Still listed, with the scans its store holds (what `GET /v1/maps` shows).
    assert_eq!(maps.names(), ["gone", "m"]);
    assert_eq!(maps.stored("gone").unwrap(), 10);
    let scan = &scans(0..10, 2)[3];
    assert_eq!(maps.search("m", &scan.key, 1).unwrap()[0].place, scan.place);
}

#[test]
fn partial_files_of_a_crashed_snapshot_leave_the_last_good_one_in_use() {
    let dir = tempfile::tempdir().unwrap();
    let before = built(dir.path(), &exact(), 200);
    let snapshots = dir.path().join("snapshots");
    // A crash while writing the next snapshot: its partial file and a partial sidecar.
    let good = std::fs::read(snapshots.join("m-1.faiss")).unwrap();
    std::fs::write(snapshots.join("m-2.faiss.tmp"), &good[..good.len() / 3]).unwrap();
    std::fs::write(snapshots.join("m.json.tmp"), "{\"format\": 1, \"cov").unwrap();
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(answers(&mut maps, "m"), before);
    drop(maps);
    assert_eq!(snapshot_files(dir.path()), ["m-1.faiss", "m.json"]);
}

fn damaged_snapshot_is_rebuilt(damage: impl Fn(&mut Vec<u8>)) {
    let dir = tempfile::tempdir().unwrap();
    let before = built(dir.path(), &exact(), 200);
    let file = dir.path().join("snapshots/m-1.faiss");
    let mut bytes = std::fs::read(&file).unwrap();
    damage(&mut bytes);
    std::fs::write(&file, bytes).unwrap();
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(answers(&mut maps, "m"), before);
    drop(maps);
    // The rebuilt index was snapshotted anew.
    assert_eq!(snapshot_files(dir.path()), ["m-2.faiss", "m.json"]);
}

#[test]
fn truncated_snapshot_is_rebuilt_from_the_store() {
    damaged_snapshot_is_rebuilt(|b| b.truncate(b.len() / 2));
}

#[test]
fn snapshot_with_a_flipped_byte_is_rebuilt_from_the_store() {
    // Past faiss's header, inside the vectors: faiss would read it without complaint.
    damaged_snapshot_is_rebuilt(|b| {
        let at = b.len() / 2;
        b[at] ^= 0x40;
    });
}

#[test]
fn missing_snapshot_is_rebuilt_from_the_store() {
    let dir = tempfile::tempdir().unwrap();
    let before = built(dir.path(), &exact(), 200);
    std::fs::remove_dir_all(dir.path().join("snapshots")).unwrap();
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(answers(&mut maps, "m"), before);
}

#[test]
fn stale_snapshot_is_repaired_with_the_scans_added_after_it() {
    let dir = tempfile::tempdir().unwrap();
    built(dir.path(), &exact(), 100);
    let mut maps = Maps::open(dir.path()).unwrap();
    let later = scans(100..150, 3);
    maps.add("m", &later).unwrap();
    // As after kill -9: acknowledged adds, no new snapshot.
    drop(maps);
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(maps.len("m").unwrap(), 150);
    for scan in &later {
        assert_eq!(
            maps.search("m", &scan.key, 1).unwrap()[0].place.frame_id,
            scan.place.frame_id
        );
    }
}

/// The child's side of the test below: adds scans, says so, and waits to be killed.
fn add_and_wait_to_be_killed(dir: &Path) {
    let mut maps = Maps::create_or_open(dir).unwrap();
    maps.ensure_map("m", &exact()).unwrap();
    maps.add("m", &scans(0..50, 1)).unwrap();
    println!("acknowledged");
    std::thread::sleep(std::time::Duration::from_secs(60));
}

#[test]
fn acknowledged_add_survives_kill_9() {
    const CHILD: &str = "ITDNET_TEST_KILL_DIR";
    if let Some(dir) = std::env::var_os(CHILD) {
        return add_and_wait_to_be_killed(Path::new(&dir));
    }
    let dir = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "acknowledged_add_survives_kill_9", "--nocapture"])
        .env(CHILD, dir.path())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let acknowledged = std::io::BufRead::lines(stdout).any(|l| l.unwrap() == "acknowledged");
    // SIGKILL: no destructor runs, nothing is flushed or snapshotted.
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(acknowledged);
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(maps.len("m").unwrap(), 50);
    for scan in scans(0..50, 1).iter().step_by(7) {
        assert_eq!(maps.search("m", &scan.key, 1).unwrap()[0].place, scan.place);
    }
}

#[test]
fn store_that_is_not_sqlite_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    built(dir.path(), &exact(), 10);
    std::fs::write(dir.path().join("store.sqlite"), vec![7u8; 8192]).unwrap();
    std::fs::remove_file(dir.path().join("store.sqlite-wal")).ok();
    let err = Maps::open(dir.path()).err().expect("refused");
    assert!(matches!(err, MapError::StoreUnusable { .. }), "{err}");
    let message = err.to_string();
    assert!(
        message.contains("store.sqlite") && message.contains("not a database"),
        "{message}"
    );
}

#[test]
fn store_with_a_malformed_key_is_refused_when_the_index_must_be_rebuilt() {
    let dir = tempfile::tempdir().unwrap();
    built(dir.path(), &exact(), 10);
    let db = rusqlite::Connection::open(dir.path().join("store.sqlite")).unwrap();
    db.execute(
        "UPDATE scans SET key = x'0102' WHERE frame_id = '00/000004'",
        [],
    )
    .unwrap();
    // The store changed behind the snapshot's back: its version did not, but
    // the snapshot must not be trusted once it is gone.
    drop(db);
    std::fs::remove_dir_all(dir.path().join("snapshots")).unwrap();
    let err = Maps::open(dir.path()).err().expect("refused");
    let message = err.to_string();
    assert!(
        message.contains("is unusable") && message.contains("map 'm', scan row 5"),
        "{message}"
    );
}

#[test]
fn deleted_map_is_gone_with_its_files_and_others_stay() {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    for name in ["a", "b"] {
        maps.ensure_map(name, &exact()).unwrap();
    }
    maps.add("a", &scans(0..20, 1)).unwrap();
    maps.add("b", &scans(0..30, 2)).unwrap();
    maps.snapshot("a").unwrap();
    maps.snapshot("b").unwrap();
    maps.delete_map("a").unwrap();
    let err = maps.search("a", &queries()[0], 1).unwrap_err();
    assert!(
        err.to_string().contains("no map 'a' (maps here: b)"),
        "{err}"
    );
    maps.close().unwrap();
    assert_eq!(snapshot_files(dir.path()), ["b-1.faiss", "b.json"]);
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(maps.names(), ["b"]);
    assert_eq!(maps.len("b").unwrap(), 30);
    // A new map of the old name starts empty, whatever files were left.
    maps.ensure_map("a", &exact()).unwrap();
    assert_eq!(maps.len("a").unwrap(), 0);
}

#[test]
fn a_map_name_the_api_could_not_reach_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    for name in ["kitti.07", "", "a/b", &"m".repeat(65)] {
        let err = maps.ensure_map(name, &exact()).unwrap_err();
        assert!(err.to_string().contains(itdnet::map::NAME_RULE), "{err}");
    }
    maps.ensure_map("kitti-07_a", &exact()).unwrap();
}

#[test]
fn map_of_another_spec_under_the_same_name_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    maps.ensure_map("m", &exact()).unwrap();
    maps.ensure_map("m", &exact()).unwrap();
    let err = maps
        .ensure_map("m", &MapSpec::exact("test", DIM + 1))
        .unwrap_err();
    assert!(matches!(err, MapError::SpecMismatch { .. }), "{err}");
    assert_eq!(
        err.to_string(),
        format!("map 'm' exists with key length {DIM}, not {}", DIM + 1)
    );
    let err = maps.ensure_map("../m", &exact()).unwrap_err();
    assert!(matches!(err, MapError::BadSpec { .. }), "{err}");
    let bad = MapSpec {
        index: IndexSpec::new("NoSuchIndex", "").unwrap(),
        ..exact()
    };
    let err = maps.ensure_map("n", &bad).unwrap_err();
    assert!(err.to_string().contains("faiss cannot build"), "{err}");
}

#[test]
fn keys_of_the_wrong_length_or_zero_are_refused_naming_the_frame() {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    maps.ensure_map("m", &exact()).unwrap();
    let mut bad = scans(0..2, 1);
    bad[1].key = vec![0.0; DIM];
    let err = maps.add("m", &bad).unwrap_err();
    assert!(
        err.to_string()
            .contains("frame id '00/000001': the zero vector has no direction"),
        "{err}"
    );
    assert_eq!(maps.len("m").unwrap(), 0);
    let err = maps.search("m", &[1.0; 3], 1).unwrap_err();
    assert!(
        err.to_string()
            .contains("3 values where the map's keys have 32"),
        "{err}"
    );
}

#[test]
fn second_open_of_a_directory_in_use_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let _maps = Maps::create_or_open(dir.path()).unwrap();
    let err = Maps::open(dir.path()).err().expect("refused");
    assert!(matches!(err, MapError::Locked { .. }), "{err}");
}

#[test]
fn opening_a_directory_without_a_store_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let err = Maps::open(dir.path()).err().expect("refused");
    assert!(err.to_string().contains("no map store here"), "{err}");
}

#[test]
fn a_lost_store_beside_snapshots_refuses_to_open_and_deletes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    built(dir.path(), &exact(), 50);
    std::fs::remove_file(dir.path().join("store.sqlite")).unwrap();
    let before = snapshot_files(dir.path());
    let err = Maps::create_or_open(dir.path()).err().expect("refused");
    let text = err.to_string();
    assert!(
        text.contains("store.sqlite") && text.contains("snapshots"),
        "{text}"
    );
    assert_eq!(snapshot_files(dir.path()), before);
    assert!(!dir.path().join("store.sqlite").exists());
}

#[test]
fn a_store_with_a_damaged_page_refuses_to_open_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    built(dir.path(), &exact(), 300);
    let store = dir.path().join("store.sqlite");
    let mut bytes = std::fs::read(&store).unwrap();
    let page = 4096;
    assert!(bytes.len() > 4 * page, "{} bytes", bytes.len());
    // A page in the middle of the file: the scans' rows, not the schema on page 1.
    let at = (bytes.len() / page / 2) * page;
    bytes[at..at + page].fill(0xAB);
    std::fs::write(&store, bytes).unwrap();
    let err = Maps::create_or_open(dir.path()).err().expect("refused");
    let text = err.to_string();
    assert!(
        text.contains("store.sqlite") && text.contains("quick_check"),
        "{text}"
    );
}

/// Runs SQL on a closed map directory's store, as a tool outside itdnet would.
fn tamper(dir: &Path, sql: &str) {
    let conn = rusqlite::Connection::open(dir.join("store.sqlite")).unwrap();
    conn.execute_batch(sql).unwrap();
}

#[test]
fn a_row_changed_outside_itdnet_is_an_error_naming_the_map_and_frame_never_a_wrong_pose() {
    let dir = tempfile::tempdir().unwrap();
    built(dir.path(), &exact(), 50);
    // Frame 7's pose moved 100 m, in place: the row's checksum no longer matches.
    let moved: Vec<u8> = std::array::from_fn::<f64, 16, _>(|k| match k {
        3 => 107.0,
        k if k % 5 == 0 => 1.0,
        _ => 7.0,
    })
    .iter()
    .flat_map(|v| v.to_le_bytes())
    .collect();
    let hex: String = moved.iter().map(|b| format!("{b:02x}")).collect();
    tamper(
        dir.path(),
        &format!("UPDATE scans SET pose = x'{hex}' WHERE frame_id = '00/000007'"),
    );
    let mut maps = Maps::open(dir.path()).unwrap();
    let err = maps
        .search("m", &scans(7..8, 1)[0].key, 1)
        .expect_err("refused");
    let text = err.to_string();
    assert!(
        text.contains("map 'm'") && text.contains("00/000007") && text.contains("checksum"),
        "{text}"
    );
    // The other rows answer as before.
    let hit = &maps.search("m", &scans(8..9, 1)[0].key, 1).unwrap()[0];
    assert_eq!(hit.place, scans(8..9, 1)[0].place);
}

/// What schema version 4 added, taken away again: a store as version 3 wrote it.
const AS_SCHEMA_3: &str = "ALTER TABLE maps DROP COLUMN calibration; PRAGMA user_version = 3;";

/// What schema versions 3 and 4 added, taken away again: a store as version 2 wrote it.
const AS_SCHEMA_2: &str = "ALTER TABLE maps DROP COLUMN calibration; \
    DROP TABLE clouds; ALTER TABLE maps DROP COLUMN graphs; \
    ALTER TABLE maps DROP COLUMN keeps_scans; ALTER TABLE maps DROP COLUMN sensor; \
    ALTER TABLE maps DROP COLUMN intensity_scale; PRAGMA user_version = 2;";

/// A calibration as `itdnet map calibrate` records it.
fn some_calibration() -> Calibration {
    Calibration {
        threshold: 0.25,
        precision: 0.95,
        recall: 0.5,
        revisits: 12,
        radius_m: 5.0,
        exclude_recent: 50,
    }
}

/// The schema version of a closed map directory's store.
fn schema_version(dir: &Path) -> i64 {
    let conn = rusqlite::Connection::open(dir.join("store.sqlite")).unwrap();
    conn.query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap()
}

#[test]
fn a_store_of_schema_2_opens_with_its_maps_recording_no_graphs_and_keeping_no_scans() {
    let dir = tempfile::tempdir().unwrap();
    let before = built(dir.path(), &exact(), 50);
    tamper(dir.path(), AS_SCHEMA_2);
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(answers(&mut maps, "m"), before);
    let spec = maps.spec("m").unwrap().clone();
    assert_eq!((spec.graphs.as_deref(), spec.keeps_scans), (None, false));
    // A map that recorded no graphs is taken on trust by any.
    spec.check_graphs("m", Some("ab12")).unwrap();
    drop(maps);
    assert_eq!(schema_version(dir.path()), 4);
}

#[test]
fn a_store_of_schema_3_opens_with_its_maps_uncalibrated_and_keeps_a_calibration_set_then() {
    let dir = tempfile::tempdir().unwrap();
    let before = built(dir.path(), &exact(), 50);
    tamper(dir.path(), AS_SCHEMA_3);
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(answers(&mut maps, "m"), before);
    assert_eq!(maps.spec("m").unwrap().calibration, None);
    let calibration = some_calibration();
    maps.set_calibration("m", Some(calibration)).unwrap();
    // A threshold JSON cannot hold is refused, and the calibration stays as it was.
    let nan = Calibration {
        threshold: f32::NAN,
        ..calibration
    };
    let err = maps.set_calibration("m", Some(nan)).unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");
    assert_eq!(maps.spec("m").unwrap().calibration, Some(calibration));
    // Building into the map again asks for its spec, which knows no calibration.
    maps.ensure_map("m", &exact()).unwrap();
    drop(maps);
    assert_eq!(schema_version(dir.path()), 4);
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(maps.spec("m").unwrap().calibration, Some(calibration));
    maps.set_calibration("m", None).unwrap();
    drop(maps);
    assert_eq!(
        Maps::open(dir.path())
            .unwrap()
            .spec("m")
            .unwrap()
            .calibration,
        None
    );
}

#[test]
fn a_store_of_schema_1_gets_its_row_checksums_at_open() {
    let dir = tempfile::tempdir().unwrap();
    let before = built(dir.path(), &exact(), 50);
    tamper(
        dir.path(),
        &format!("{AS_SCHEMA_2} ALTER TABLE scans DROP COLUMN crc; PRAGMA user_version = 1;"),
    );
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(answers(&mut maps, "m"), before);
    drop(maps);
    let conn = rusqlite::Connection::open(dir.path().join("store.sqlite")).unwrap();
    let version: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap();
    let unchecked: i64 = conn
        .query_row("SELECT count(*) FROM scans WHERE crc = 0", [], |r| r.get(0))
        .unwrap();
    assert_eq!((version, unchecked), (4, 0));
}

/// A map of learned-descriptor shape described by the graph `graphs`, keeping its scans.
fn kept(graphs: &str) -> MapSpec {
    MapSpec {
        graphs: Some(graphs.into()),
        keeps_scans: true,
        ..exact()
    }
}

/// Scans `range` with a cloud each: one point whose x is the scan's number.
fn scans_with_clouds(range: std::ops::Range<usize>) -> Vec<Scan> {
    scans(range, 1)
        .into_iter()
        .map(|scan| Scan {
            cloud: Some(Arc::new(PointCloud::new(vec![Point {
                x: scan.place.frame as f32,
                y: 2.0,
                z: 3.0,
                intensity: 0.5,
            }]))),
            ..scan
        })
        .collect()
}

/// A key of `dim` values that only a cloud whose point has x = `i` gets: what a new
/// descriptor of the kept points could be.
fn key_of_point(x: f32, dim: usize) -> Vec<f32> {
    let i = x as usize;
    (0..dim)
        .map(|k| {
            if k == i % dim {
                1.0
            } else {
                0.01 * (i / dim) as f32
            }
        })
        .collect()
}

#[test]
fn a_map_described_by_other_graphs_is_refused_naming_both_and_the_way_out() {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    maps.ensure_map("m", &kept("aaaa")).unwrap();
    maps.ensure_map("m", &kept("aaaa")).unwrap();
    let err = maps.ensure_map("m", &kept("bbbb")).unwrap_err();
    assert!(matches!(err, MapError::OtherGraphs { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("aaaa") && text.contains("bbbb") && text.contains("itdnet map redescribe"),
        "{text}"
    );
    let spec = maps.spec("m").unwrap();
    assert!(spec.check_graphs("m", Some("aaaa")).is_ok());
    assert!(spec.check_graphs("m", None).is_err());
    // Keeping scans is part of the layout: asking for a map that keeps none is a mismatch.
    let err = maps
        .ensure_map(
            "m",
            &MapSpec {
                keeps_scans: false,
                ..kept("aaaa")
            },
        )
        .unwrap_err();
    assert!(matches!(err, MapError::SpecMismatch { .. }), "{err}");
}

#[test]
fn a_map_that_keeps_its_scans_refuses_one_without_points_and_deletes_points_with_their_scan() {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    maps.ensure_map("m", &kept("aaaa")).unwrap();
    let err = maps.add("m", &scans(0..1, 1)).unwrap_err();
    assert!(err.to_string().contains("without its points"), "{err}");
    maps.add("m", &scans_with_clouds(0..10)).unwrap();
    // The same scans again: unchanged.
    assert_eq!(
        maps.add("m", &scans_with_clouds(0..10)).unwrap().present,
        10
    );
    maps.remove("m", &["00/000003"]).unwrap();
    maps.close().unwrap();
    let conn = rusqlite::Connection::open(dir.path().join("store.sqlite")).unwrap();
    let clouds: i64 = conn
        .query_row("SELECT count(*) FROM clouds", [], |r| r.get(0))
        .unwrap();
    assert_eq!(clouds, 9);
}

#[test]
fn redescribe_gives_every_kept_scan_its_new_key_and_records_the_graphs_across_a_reopen() {
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    maps.ensure_map("m", &kept("aaaa")).unwrap();
    maps.add("m", &scans_with_clouds(0..40)).unwrap();
    maps.snapshot("m").unwrap();
    // The old graphs' threshold, which says nothing of the new graphs' distances.
    let calibration = some_calibration();
    maps.set_calibration("m", Some(calibration)).unwrap();
    // New keys of another length, made from each scan's kept points, in chunks of 7.
    let mut chunks = 0;
    let described = maps
        .redescribe("m", Some("bbbb"), 7, |clouds: &[PointCloud]| {
            chunks += 1;
            Ok::<_, MapError>(
                clouds
                    .iter()
                    .map(|c| (key_of_point(c.points[0].x, 48), None))
                    .collect(),
            )
        })
        .unwrap();
    assert_eq!((described, chunks), (40, 6));
    maps.close().unwrap();

    let mut maps = Maps::open(dir.path()).unwrap();
    let spec = maps.spec("m").unwrap().clone();
    assert_eq!((spec.graphs.as_deref(), spec.dim), (Some("bbbb"), 48));
    assert_eq!(spec.calibration, None);
    for i in [0usize, 17, 39] {
        let hit = &maps.search("m", &key_of_point(i as f32, 48), 1).unwrap()[0];
        assert_eq!(hit.place.frame as usize, i);
        assert!(hit.distance < 1e-6, "{}", hit.distance);
    }
}

#[test]
fn a_redescription_that_fails_midway_leaves_the_map_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    let before = {
        let mut maps = Maps::create_or_open(dir.path()).unwrap();
        maps.ensure_map("m", &kept("aaaa")).unwrap();
        maps.add("m", &scans_with_clouds(0..30)).unwrap();
        let mut chunk = 0;
        let err = maps
            .redescribe("m", Some("bbbb"), 10, |clouds: &[PointCloud]| {
                chunk += 1;
                if chunk == 3 {
                    return Err(MapError::BadSpec {
                        name: "m".into(),
                        reason: "the graphs failed".into(),
                    });
                }
                Ok(clouds.iter().map(|_| (vec![1.0; DIM], None)).collect())
            })
            .unwrap_err();
        assert!(err.to_string().contains("the graphs failed"), "{err}");
        assert_eq!(maps.spec("m").unwrap().graphs.as_deref(), Some("aaaa"));
        let answers = answers(&mut maps, "m");
        maps.close().unwrap();
        answers
    };
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(answers(&mut maps, "m"), before);
}

#[test]
fn redescribe_of_a_map_that_keeps_no_scans_is_refused_saying_how_to_rebuild() {
    let dir = tempfile::tempdir().unwrap();
    built(dir.path(), &exact(), 5);
    let mut maps = Maps::open(dir.path()).unwrap();
    let err = maps
        .redescribe("m", None, 8, |_: &[PointCloud]| -> Result<_, MapError> {
            unreachable!("no scan is kept")
        })
        .unwrap_err();
    assert!(matches!(err, MapError::NoKeptScans { .. }), "{err}");
    assert!(err.to_string().contains("--keep-scans"), "{err}");
}

#[test]
fn automatic_index_turns_to_ivf_as_the_map_grows_past_the_threshold_and_back_as_it_shrinks() {
    use itdnet::map::index::EXACT_BELOW;
    let dir = tempfile::tempdir().unwrap();
    let mut maps = Maps::create_or_open(dir.path()).unwrap();
    let spec = MapSpec {
        index: IndexSpec::auto(),
        ..MapSpec::exact("test", DIM)
    };
    maps.ensure_map("m", &spec).unwrap();
    let all = scans(0..EXACT_BELOW, 1);
    maps.add("m", &all[..EXACT_BELOW - 5]).unwrap();
    assert_eq!(maps.index_in_use("m").unwrap(), IndexSpec::exact());
    maps.add("m", &all[EXACT_BELOW - 5..]).unwrap();
    let ivf = maps.index_in_use("m").unwrap();
    assert_eq!((ivf.factory(), ivf.search()), ("IVF256,Flat", "nprobe=16"));
    let hit = &maps.search("m", &all[1234].key, 1).unwrap()[0];
    assert_eq!(hit.place.frame_id, all[1234].place.frame_id);
    maps.close().unwrap();
    // Reopened from its snapshot, it is the same IVF; a removal below the threshold
    // makes it exact again.
    let mut maps = Maps::open(dir.path()).unwrap();
    assert_eq!(maps.index_in_use("m").unwrap(), ivf);
    let gone: Vec<&str> = all[..3].iter().map(|s| s.place.frame_id.as_str()).collect();
    assert_eq!(maps.remove("m", &gone).unwrap(), 3);
    assert_eq!(maps.index_in_use("m").unwrap(), IndexSpec::exact());
    assert_eq!(maps.len("m").unwrap(), EXACT_BELOW - 3);
}
