//! The last queries' answers, kept in memory for the operator page (`/ui`) and
//! `GET /v1/queries/recent`: where each query matched, how near, how fast. A bounded ring:
//! the oldest answer goes when a new one comes; nothing is written to disk.

use std::collections::VecDeque;
use std::sync::Mutex;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::Serialize;

use crate::map::lock;
use crate::place::query::Answer;

/// Answers kept.
pub const KEPT: usize = 200;

/// One answered query.
#[derive(Clone, Debug, Serialize)]
pub struct RecentQuery {
    /// When it was answered, seconds since the Unix epoch.
    pub time: f64,
    /// The map searched.
    pub map: String,
    /// Whether the nearest place matched.
    #[serde(rename = "match")]
    pub is_match: bool,
    /// The nearest place's frame id, if the map had one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_id: Option<String>,
    /// Its position: x, y, z of its pose.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position: Option<[f64; 3]>,
    /// Its descriptor distance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distance: Option<f32>,
    /// The server's time on it, milliseconds (the stages' sum).
    pub ms: f64,
}

/// The ring of answers.
#[derive(Default)]
pub struct RecentQueries(Mutex<VecDeque<RecentQuery>>);

impl RecentQueries {
    /// Keeps `answer`, which took `ms`.
    pub fn push(&self, answer: &Answer, ms: f64) {
        let nearest = answer.places.first();
        let time = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let query = RecentQuery {
            time,
            map: answer.map.clone(),
            is_match: answer.is_match,
            frame_id: nearest.map(|f| f.place.frame_id.clone()),
            position: nearest.map(|f| {
                let p = &f.place.pose;
                [p[3], p[7], p[11]]
            }),
            distance: nearest.map(|f| f.distance),
            ms,
        };
        let mut ring = lock(&self.0);
        if ring.len() == KEPT {
            ring.pop_front();
        }
        ring.push_back(query);
    }

    /// The last `limit` answers (of map `map`, if given), newest first.
    pub fn last(&self, map: Option<&str>, limit: usize) -> Vec<RecentQuery> {
        lock(&self.0)
            .iter()
            .rev()
            .filter(|q| map.is_none_or(|m| q.map == m))
            .take(limit)
            .cloned()
            .collect()
    }

    /// A deleted map's answers go with it.
    pub fn forget_map(&self, map: &str) {
        lock(&self.0).retain(|q| q.map != map);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::Place;
    use crate::place::query::Found;

    fn answer(map: &str, frame: u32) -> Answer {
        let mut pose = [0.0; 16];
        (pose[3], pose[7], pose[11]) = (f64::from(frame), 2.0, 3.0);
        Answer {
            map: map.into(),
            descriptor: "scancontext".into(),
            threshold: 0.3,
            threshold_precision: None,
            is_match: frame.is_multiple_of(2),
            places: vec![Found {
                place: Place {
                    frame_id: format!("f{frame}"),
                    sequence: "s".into(),
                    frame,
                    timestamp: 0.0,
                    pose,
                },
                distance: 0.1,
                yaw_deg: None,
            }],
        }
    }

    #[test]
    fn the_ring_keeps_the_newest_answers_first_and_forgets_a_deleted_map() {
        let recent = RecentQueries::default();
        for frame in 0..(KEPT as u32 + 5) {
            recent.push(
                &answer(if frame.is_multiple_of(3) { "a" } else { "b" }, frame),
                1.0,
            );
        }
        let all = recent.last(None, usize::MAX);
        assert_eq!(all.len(), KEPT);
        assert_eq!(all[0].frame_id.as_deref(), Some("f204"));
        assert_eq!(all[0].position, Some([204.0, 2.0, 3.0]));
        assert!(recent.last(Some("a"), 3).iter().all(|q| q.map == "a"));
        recent.forget_map("a");
        assert!(recent.last(None, usize::MAX).iter().all(|q| q.map == "b"));
    }
}
