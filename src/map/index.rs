//! The faiss half of a map: vectors under the store's row ids, searched by L2 distance.
//!
//! Any faiss index-factory string works: exact `Flat`, `IVF4096,Flat`, `HNSW32`, ... An
//! index that cannot keep arbitrary ids itself (Flat, HNSW) is wrapped in `IDMap2`; IVF
//! keeps them in its lists and must not be wrapped (IDMap's remove assumes the inner index
//! renumbers its vectors as Flat does, which IVF does not). An index that needs training
//! is trained on the vectors it is built with.
//!
//! Or `auto` ([`IndexSpec::auto`]), which chooses by the number of vectors so that nobody
//! has to know faiss: exact search below [`EXACT_BELOW`] vectors, where streaming them all
//! takes about a millisecond, and IVF with exact lists above, its list count and nprobe
//! growing with the size ([`IndexSpec::resolved`]). The map rebuilds an automatic index
//! whenever its size calls for another one.

use std::path::Path;

use faiss::error::{Error, Result};
use faiss::index::IndexImpl;
use faiss::index::autotune::ParameterSpace;
use faiss::selector::IdSelector;
use faiss::{Idx, Index, MetricType};

/// A faiss index-factory string and the search-time parameters to set on it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IndexSpec {
    factory: String,
    search: String,
}

/// Below this many vectors an automatic index searches exactly: 20k 256-d keys are 20 MB,
/// about a millisecond to stream on one core of the development machine (BENCHMARKS.md).
pub const EXACT_BELOW: usize = 20_000;

const AUTO: &str = "auto";

impl IndexSpec {
    /// The index chosen by the map's size ([`IndexSpec::resolved`]).
    pub fn auto() -> Self {
        Self {
            factory: AUTO.into(),
            search: String::new(),
        }
    }

    /// Whether this is [`IndexSpec::auto`].
    pub fn is_auto(&self) -> bool {
        self.factory == AUTO
    }

    /// The index an automatic spec chooses for `n` vectors; any other spec is itself.
    /// Exact below [`EXACT_BELOW`]; above, `IVF<lists>,Flat` with lists the largest power of
    /// two at most 2 sqrt(n) (512 at 100k, 1024 at 1M: faiss trains each list on 39 or
    /// more vectors) and nprobe a sixteenth of them, the share that found exact search's
    /// top-1 in every revisit query over 1M (BENCHMARKS.md, "Map").
    ///
    /// An `IVF<lists>,…` index holding fewer than `lists` vectors, too few to train its
    /// lists, is searched exactly until it holds enough, then built as itself, trained on
    /// all of them (so that uploads of any size fill it, and a map shrunk below its lists
    /// can always be rebuilt).
    pub fn resolved(&self, n: usize) -> Self {
        if self.ivf_lists().is_some_and(|lists| n < lists) {
            return Self::exact();
        }
        if !self.is_auto() {
            return self.clone();
        }
        if n < EXACT_BELOW {
            return Self::exact();
        }
        let lists = 1usize << (2.0 * (n as f64).sqrt()).log2().floor() as u32;
        Self {
            factory: format!("IVF{lists},Flat"),
            search: format!("nprobe={}", lists / 16),
        }
    }

    /// The lists of an `IVF<lists>,…` factory.
    fn ivf_lists(&self) -> Option<usize> {
        let rest = self.factory.strip_prefix("IVF")?;
        rest.split(|c: char| !c.is_ascii_digit())
            .next()?
            .parse()
            .ok()
    }

    /// Exact search: `IDMap2,Flat`.
    pub fn exact() -> Self {
        Self {
            factory: "IDMap2,Flat".into(),
            search: String::new(),
        }
    }

    /// An index from a factory string (`IVF4096,Flat`, `HNSW32`) and search parameters in
    /// faiss's `name=value` form, comma-separated (`nprobe=64`, `efSearch=128`); refused
    /// when a parameter does not parse (faiss checks the factory string when it builds).
    pub fn new(factory: &str, search: &str) -> std::result::Result<Self, String> {
        let factory = factory.trim();
        if factory == AUTO {
            return match search.trim() {
                "" => Ok(Self::auto()),
                s => Err(format!(
                    "search parameters '{s}' with the automatic index, which sets its own"
                )),
            };
        }
        // An IVF index keeps its vectors' ids itself; IDMap around it would compact its id
        // table on removal while the IVF lists keep the old positions.
        if factory.starts_with("IDMap") && factory.contains("IVF") {
            return Err(format!(
                "'{factory}': an IVF index keeps its own ids; give it without the IDMap prefix"
            ));
        }
        let keeps_ids = factory.starts_with("IDMap") || factory.contains("IVF");
        let factory = if keeps_ids {
            factory.to_owned()
        } else {
            format!("IDMap2,{factory}")
        };
        let spec = Self {
            factory,
            search: search.trim().to_owned(),
        };
        spec.parameters()?;
        Ok(spec)
    }

    /// The factory string faiss builds from.
    pub fn factory(&self) -> &str {
        &self.factory
    }

    /// The search parameters, as given.
    pub fn search(&self) -> &str {
        &self.search
    }

    fn parameters(&self) -> std::result::Result<Vec<(&str, f64)>, String> {
        self.search
            .split(',')
            .filter(|p| !p.trim().is_empty())
            .map(|p| match p.split_once('=') {
                Some((name, value)) => value
                    .trim()
                    .parse::<f64>()
                    .map(|v| (name.trim(), v))
                    .map_err(|_| format!("search parameter '{p}': '{value}' is not a number")),
                None => Err(format!("search parameter '{p}' is not name=value")),
            })
            .collect()
    }
}

/// `IVF512,Flat nprobe=32`: the factory string, then the search parameters if any.
impl std::fmt::Display for IndexSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.factory)?;
        if !self.search.is_empty() {
            write!(f, " {}", self.search)?;
        }
        Ok(())
    }
}

/// A faiss index over L2 distance whose vector ids are the store's row ids.
pub struct VectorIndex {
    inner: IndexImpl,
    /// What it was built as: never [`IndexSpec::auto`], which resolves to one.
    spec: IndexSpec,
}

impl VectorIndex {
    /// Builds an index of `dim`-long vectors (row-major in `vectors`, one per id),
    /// training it on them first when it needs training and they are not empty. An
    /// automatic spec builds the index it chooses for `ids.len()` vectors.
    pub fn build(spec: &IndexSpec, dim: usize, ids: &[i64], vectors: &[f32]) -> Result<Self> {
        let spec = spec.resolved(ids.len());
        let dim = u32::try_from(dim).map_err(|_| Error::IndexDescription)?;
        let mut index = Self {
            inner: faiss::index_factory(dim, &spec.factory, MetricType::L2)?,
            spec,
        };
        if !index.inner.is_trained() && !vectors.is_empty() {
            index.inner.train(vectors)?;
        }
        index.apply_search_parameters()?;
        if !ids.is_empty() {
            index.add(ids, vectors)?;
        }
        Ok(index)
    }

    /// Reads an index written by [`VectorIndex::write`] and sets the search parameters
    /// (an automatic spec's, for the number of vectors read).
    pub fn read(path: &Path, spec: &IndexSpec) -> Result<Self> {
        let inner = faiss::read_index(path.to_str().ok_or(Error::BadFilePath)?)?;
        let spec = spec.resolved(inner.ntotal() as usize);
        let mut index = Self { inner, spec };
        index.apply_search_parameters()?;
        Ok(index)
    }

    /// The index it is, an automatic spec resolved.
    pub fn spec(&self) -> &IndexSpec {
        &self.spec
    }

    /// Whether an index of `spec` holding `n` vectors would be another one than this:
    /// an automatic index outgrown (or shrunk past a threshold).
    pub fn needs_rebuild(&self, spec: &IndexSpec, n: usize) -> bool {
        spec.resolved(n) != self.spec
    }

    /// Writes the index to one file.
    pub fn write(&self, path: &Path) -> Result<()> {
        faiss::write_index(&self.inner, path.to_str().ok_or(Error::BadFilePath)?)
    }

    /// Sets the search parameters of a spec of the same index (nprobe, efSearch: a
    /// benchmark's sweep); those it does not name keep their values.
    pub fn set_search_parameters(&mut self, spec: &IndexSpec) -> Result<()> {
        if spec.factory != self.spec.factory {
            return Err(Error::IndexDescription);
        }
        self.spec = spec.clone();
        self.apply_search_parameters()
    }

    fn apply_search_parameters(&mut self) -> Result<()> {
        let parameters = self.spec.parameters().map_err(|_| Error::ParameterName)?;
        if parameters.is_empty() {
            return Ok(());
        }
        let space = ParameterSpace::new()?;
        for (name, value) in parameters {
            space.set_index_parameter(&self.inner, name, value)?;
        }
        Ok(())
    }

    /// Vectors held.
    pub fn len(&self) -> usize {
        self.inner.ntotal() as usize
    }

    /// Whether it holds no vector.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Length of each vector.
    pub fn dim(&self) -> usize {
        self.inner.d() as usize
    }

    /// Whether vectors can be added (an IVF index must be trained first).
    pub fn is_trained(&self) -> bool {
        self.inner.is_trained()
    }

    /// Adds vectors (row-major) under the given ids.
    pub fn add(&mut self, ids: &[i64], vectors: &[f32]) -> Result<()> {
        let ids: Vec<Idx> = ids.iter().map(|&id| Idx::new(id as u64)).collect();
        self.inner.add_with_ids(vectors, &ids)
    }

    /// Removes the vectors of these ids; returns how many it removed. HNSW cannot remove
    /// and answers with an error.
    pub fn remove(&mut self, ids: &[i64]) -> Result<usize> {
        let ids: Vec<Idx> = ids.iter().map(|&id| Idx::new(id as u64)).collect();
        self.inner.remove_ids(&IdSelector::batch(&ids)?)
    }

    /// The `k` nearest ids to one query (at most all of them), nearest first, with squared
    /// L2 distances; on the calling thread alone (one query leaves faiss nothing worth
    /// sharing out).
    pub fn search(&mut self, query: &[f32], k: usize) -> Result<Vec<(i64, f32)>> {
        if self.is_empty() || k == 0 {
            return Ok(Vec::new());
        }
        let _one_thread = super::omp::OneThread::new();
        // faiss allocates k results whatever the index holds: a huge k must not reach it.
        let found = self.inner.search(query, k.min(self.len()))?;
        Ok(found
            .labels
            .iter()
            .zip(&found.distances)
            .filter_map(|(label, &d)| label.get().map(|id| (id as i64, d)))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_id_map_around_an_ivf_index_is_refused() {
        let err = IndexSpec::new("IDMap2,IVF256,Flat", "").unwrap_err();
        assert!(err.contains("without the IDMap prefix"), "{err}");
    }

    #[test]
    fn flat_and_hnsw_get_an_id_map_and_ivf_does_not() {
        assert_eq!(IndexSpec::new("Flat", "").unwrap().factory(), "IDMap2,Flat");
        assert_eq!(
            IndexSpec::new("HNSW32", "efSearch=64").unwrap().factory(),
            "IDMap2,HNSW32"
        );
        assert_eq!(
            IndexSpec::new("IVF16,Flat", "nprobe=4").unwrap().factory(),
            "IVF16,Flat"
        );
    }

    #[test]
    fn automatic_index_is_exact_when_small_and_ivf_growing_with_the_size_above() {
        let auto = IndexSpec::new("auto", "").unwrap();
        assert!(auto.is_auto());
        assert_eq!(auto.resolved(0), IndexSpec::exact());
        assert_eq!(auto.resolved(EXACT_BELOW - 1), IndexSpec::exact());
        let at = |n| {
            let spec = auto.resolved(n);
            (spec.factory().to_owned(), spec.search().to_owned())
        };
        assert_eq!(at(EXACT_BELOW), ("IVF256,Flat".into(), "nprobe=16".into()));
        assert_eq!(at(100_000), ("IVF512,Flat".into(), "nprobe=32".into()));
        assert_eq!(at(1_000_000), ("IVF1024,Flat".into(), "nprobe=64".into()));
        let flat = IndexSpec::new("Flat", "").unwrap();
        assert_eq!(flat.resolved(1_000_000), flat);
        assert!(IndexSpec::new("auto", "nprobe=3").is_err());
    }

    #[test]
    fn automatic_index_builds_what_its_size_calls_for_and_says_when_it_is_outgrown() {
        let auto = IndexSpec::auto();
        let data = vectors(EXACT_BELOW, 8);
        let ids: Vec<i64> = (1..=EXACT_BELOW as i64).collect();
        let n = EXACT_BELOW - 10;
        let small = VectorIndex::build(&auto, 8, &ids[..n], &data[..8 * n]).unwrap();
        assert_eq!(small.spec(), &IndexSpec::exact());
        assert!(!small.needs_rebuild(&auto, n + 9));
        assert!(small.needs_rebuild(&auto, EXACT_BELOW));
        let mut large = VectorIndex::build(&auto, 8, &ids, &data).unwrap();
        assert_eq!(large.spec().factory(), "IVF256,Flat");
        assert_eq!(
            large.search(&data[8 * 99..8 * 100], 1).unwrap()[0],
            (100, 0.0)
        );
        let dir = tempfile::tempdir().unwrap();
        large.write(&dir.path().join("ivf.faiss")).unwrap();
        let read = VectorIndex::read(&dir.path().join("ivf.faiss"), &auto).unwrap();
        assert_eq!(read.spec(), large.spec());
    }

    #[test]
    fn a_k_beyond_the_index_returns_every_vector_without_allocating_k() {
        let data = vectors(5, 8);
        let mut index =
            VectorIndex::build(&IndexSpec::exact(), 8, &[1, 2, 3, 4, 5], &data).unwrap();
        let found = index.search(&data[..8], usize::MAX).unwrap();
        assert_eq!(found.len(), 5);
        assert_eq!(found[0], (1, 0.0));
    }

    #[test]
    fn search_parameter_that_does_not_parse_is_refused() {
        let err = IndexSpec::new("IVF16,Flat", "nprobe=many").unwrap_err();
        assert!(err.contains("'many' is not a number"), "{err}");
        assert!(IndexSpec::new("Flat", "nprobe").is_err());
    }

    /// Distinct pseudo-random vectors (a multiplicative hash of the position).
    fn vectors(n: usize, dim: usize) -> Vec<f32> {
        (0..(n * dim) as u64)
            .map(|i| (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as f32 / (1u64 << 24) as f32)
            .collect()
    }

    #[test]
    fn search_answers_with_the_store_ids_nearest_first() {
        let data = vectors(50, 8);
        let ids: Vec<i64> = (0..50).map(|i| 1000 + i).collect();
        let mut index = VectorIndex::build(&IndexSpec::exact(), 8, &ids, &data).unwrap();
        let found = index.search(&data[8 * 17..8 * 18], 3).unwrap();
        assert_eq!(found[0], (1017, 0.0));
        assert!(found[1].1 >= found[0].1 && found[2].1 >= found[1].1);
        assert_eq!(index.remove(&[1017, 5]).unwrap(), 1);
        assert_eq!(index.len(), 49);
        assert_ne!(index.search(&data[8 * 17..8 * 18], 1).unwrap()[0].0, 1017);
    }

    #[test]
    fn an_ivf_index_below_its_lists_is_exact_until_it_holds_enough_to_train_them() {
        let spec = IndexSpec::new("IVF16,Flat", "nprobe=4").unwrap();
        assert_eq!(spec.resolved(15), IndexSpec::exact());
        assert_eq!(spec.resolved(16), spec);
        let data = vectors(15, 8);
        let ids: Vec<i64> = (1..=15).collect();
        let small = VectorIndex::build(&spec, 8, &ids, &data).unwrap();
        assert_eq!(small.spec(), &IndexSpec::exact());
        assert!(!small.needs_rebuild(&spec, 15) && small.needs_rebuild(&spec, 16));
    }

    #[test]
    fn ivf_is_trained_on_the_vectors_it_is_built_with_and_hnsw_cannot_remove() {
        let data = vectors(400, 8);
        let ids: Vec<i64> = (1..=400).collect();
        let spec = IndexSpec::new("IVF4,Flat", "nprobe=4").unwrap();
        let mut ivf = VectorIndex::build(&spec, 8, &ids, &data).unwrap();
        assert!(ivf.is_trained());
        assert_eq!(ivf.search(&data[..8], 1).unwrap()[0], (1, 0.0));
        assert_eq!(ivf.remove(&[1]).unwrap(), 1);
        let spec = IndexSpec::new("HNSW8", "").unwrap();
        let mut hnsw = VectorIndex::build(&spec, 8, &ids, &data).unwrap();
        assert_eq!(hnsw.search(&data[..8], 1).unwrap()[0].0, 1);
        assert!(hnsw.remove(&[1]).is_err());
    }
}
