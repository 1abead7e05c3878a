//! A dataset folder: source assets gathered from folders and synthetic families, split by
//! [`super::split`], turned into records in parallel, written as `records/*.safetensors` plus a manifest.
//!
//! Layout of `OUT/`: `records/<source id, '/' as '__'>.a<augmentation>.safetensors`; `manifest.jsonl`
//! (`manifest.<k>-of-<n>.jsonl` for shard k of n), one row per record: `record`, `source`, `license`,
//! `split`, `group`, `augmentation`, `content_hash`, `record_hash` (FNV-1a of the record file), `joints`,
//! `vertices`, `surface_voxels`, `bone_voxels`, `tokens`; `failures.jsonl` (or
//! `failures.<k>-of-<n>.jsonl`), one row per source that failed, with its reason.
//!
//! Incremental: a record whose file exists with the same content hash and config hash is kept as it is.
//! Deterministic: a record depends only on its source, augmentation and config, so the bytes do not
//! depend on the thread count, the shard split or which records were already there. Shards split the
//! sources (all augmentations of a source in one shard), by index in id order.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::split::{source_group, split_of};
use super::{build_record, DatasetError, Record, RecordConfig, SourceAsset};
use crate::asset::{self, RiggedAsset};
use crate::features::{FeatureBackbone, LiftTimings};
use crate::fs::{fnv1a, write_atomic};
use crate::synth::{self, Family, SynthOptions};

/// Where source assets come from.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceSpec {
    /// A folder of rigged `.glb` / `.gltf` files; its `manifest.jsonl` (rows with `path`, `id`, `license`,
    /// `source`, `family`, as in the shared data) names and groups them when present.
    Folder(PathBuf),
    /// `count` creatures of a `rigel synth` family (seeds from the build seed).
    Synth { family: Family, count: usize },
}

/// A build request.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    pub sources: Vec<SourceSpec>,
    /// Augmentations per source besides the asset as given.
    pub poses: usize,
    pub config: RecordConfig,
    pub out: PathBuf,
    /// `(k, n)`: build shard `k` of `n` (0-based).
    pub shard: (usize, usize),
}

/// What a build did.
#[derive(Clone, Debug, Default)]
pub struct BuildReport {
    pub written: usize,
    pub up_to_date: usize,
    /// `(source, reason)` of every source that failed.
    pub failures: Vec<(String, String)>,
    /// Summed lifting phases of the records built now.
    pub lift: LiftTimings,
    pub manifest: PathBuf,
}

/// A record's manifest row, with its lifting time when it was built now (not kept).
type ManifestEntry = (serde_json::Value, Option<LiftTimings>);

/// A source before loading: where its asset comes from and its manifest facts.
#[derive(Clone, Debug)]
struct Pending {
    id: String,
    license: String,
    group: String,
    origin: Origin,
}

#[derive(Clone, Debug)]
enum Origin {
    File(PathBuf),
    Synth { family: Family, seed: u64 },
}

/// Errors that stop a build before any record (bad folders, unwritable output).
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error("{path}: {detail}")]
    Input { path: PathBuf, detail: String },
    #[error(transparent)]
    Write(#[from] crate::fs::WriteError),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("shard {k}/{n}: k must be below n")]
    Shard { k: usize, n: usize },
}

/// Builds (or brings up to date) the dataset of `options` with `backbone`.
pub fn build_dataset(
    options: &BuildOptions,
    backbone: &dyn FeatureBackbone,
    backbone_name: &str,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<BuildReport, BuildError> {
    let (k, n) = options.shard;
    if k >= n {
        return Err(BuildError::Shard { k, n });
    }
    let mut pending = gather(&options.sources, options.config.seed)?;
    pending.sort_by(|a, b| a.id.cmp(&b.id));
    let total = pending.len();
    let group_size = |group: &str| pending.iter().filter(|p| p.group == group).count();
    let splits: Vec<_> = pending.iter().map(|p| split_of(&p.group, group_size(&p.group), total)).collect();
    let records_dir = options.out.join("records");
    std::fs::create_dir_all(&records_dir)
        .map_err(|source| BuildError::Io { path: records_dir.clone(), source })?;
    let mine: Vec<usize> = (0..total).filter(|i| i % n == k).collect();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<Vec<ManifestEntry>, (String, String)>> = mine
        .par_iter()
        .map(|&i| {
            let p = &pending[i];
            // Record errors start with the source id, which the failure row holds already.
            let fail = |e: &dyn std::fmt::Display| {
                let text = e.to_string();
                let reason = text.strip_prefix(&format!("{}: ", p.id)).map_or(text.clone(), str::to_string);
                (p.id.clone(), reason)
            };
            let (asset, content_hash) = load(&p.origin).map_err(|e| fail(&e))?;
            let source = SourceAsset {
                id: p.id.clone(),
                license: p.license.clone(),
                split: splits[i],
                content_hash,
                asset,
            };
            let config_hash = options.config.hash(backbone_name);
            let rows = (0..=options.poses)
                .map(|a| {
                    let name = format!("{}.a{a}.safetensors", p.id.replace(['/', '\\'], "__"));
                    let path = records_dir.join(&name);
                    let kept = Record::load(&path)
                        .ok()
                        .filter(|r| r.content_hash == content_hash && r.config_hash == config_hash);
                    let (record, timings) = match kept {
                        Some(record) => (record, None),
                        None => {
                            let record = build_record(&source, a, &options.config, backbone, backbone_name)?;
                            record.save(&path)?;
                            let timings = record.lift_timings;
                            (record, Some(timings))
                        }
                    };
                    let bytes = std::fs::read(&path)
                        .map_err(|source| crate::nn::io::IoError::Io { path: path.clone(), source })?;
                    Ok((manifest_row(&record, &p.group, &format!("records/{name}"), fnv1a(bytes)), timings))
                })
                .collect::<Result<Vec<_>, DatasetError>>()
                .map_err(|e| fail(&e));
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1, mine.len());
            rows
        })
        .collect();
    let mut report = BuildReport::default();
    let (mut manifest, mut failures) = (String::new(), String::new());
    for result in results {
        match result {
            Ok(rows) => {
                for (row, timings) in rows {
                    manifest.push_str(&row.to_string());
                    manifest.push('\n');
                    match timings {
                        Some(t) => {
                            report.written += 1;
                            report.lift.prepare_ms += t.prepare_ms;
                            report.lift.render_ms += t.render_ms;
                            report.lift.backbone_ms += t.backbone_ms;
                            report.lift.sample_ms += t.sample_ms;
                        }
                        None => report.up_to_date += 1,
                    }
                }
            }
            Err((source, reason)) => {
                failures.push_str(&serde_json::json!({ "source": source, "reason": reason }).to_string());
                failures.push('\n');
                report.failures.push((source, reason));
            }
        }
    }
    let suffix = if n == 1 { String::new() } else { format!(".{k}-of-{n}") };
    write_atomic(&options.out.join(format!("failures{suffix}.jsonl")), failures.as_bytes())?;
    report.manifest = options.out.join(format!("manifest{suffix}.jsonl"));
    write_atomic(&report.manifest, manifest.as_bytes())?;
    Ok(report)
}

fn manifest_row(record: &Record, group: &str, path: &str, record_hash: u64) -> serde_json::Value {
    serde_json::json!({
        "record": path,
        "source": record.source_id,
        "license": record.license,
        "split": record.split,
        "group": group,
        "augmentation": record.augmentation,
        "content_hash": format!("{:016x}", record.content_hash),
        "record_hash": format!("{record_hash:016x}"),
        "joints": record.joints(),
        "vertices": record.vertex_positions.len(),
        "surface_voxels": record.surface_coords.len(),
        "bone_voxels": record.bone_coords.len(),
        "tokens": record.skeleton_tokens.len(),
    })
}

/// Every source of `specs`, with ids, licences and groups.
fn gather(specs: &[SourceSpec], seed: u64) -> Result<Vec<Pending>, BuildError> {
    let mut out = Vec::new();
    for spec in specs {
        match spec {
            SourceSpec::Folder(dir) => out.extend(folder_sources(dir)?),
            SourceSpec::Synth { family, count } => out.extend((0..*count).map(|i| {
                let id = format!("synth/{}/{i}", family.name());
                Pending {
                    group: source_group(&id, None, None),
                    id,
                    license: "generated by rigel synth".into(),
                    origin: Origin::Synth {
                        family: *family,
                        seed: synth::sample_seed(seed, *family, i as u64),
                    },
                }
            })),
        }
    }
    let mut ids: Vec<&str> = out.iter().map(|p| p.id.as_str()).collect();
    ids.sort_unstable();
    if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
        return Err(BuildError::Input {
            path: PathBuf::from(w[0]),
            detail: "two sources have this id".into(),
        });
    }
    Ok(out)
}

/// The rigged files of a folder: its manifest's rows, or every `.glb` / `.gltf` below it.
fn folder_sources(dir: &Path) -> Result<Vec<Pending>, BuildError> {
    let input = |detail: String| BuildError::Input { path: dir.to_path_buf(), detail };
    if !dir.is_dir() {
        return Err(input("not a folder".into()));
    }
    let manifest = dir.join("manifest.jsonl");
    if manifest.is_file() {
        let text = std::fs::read_to_string(&manifest)
            .map_err(|source| BuildError::Io { path: manifest.clone(), source })?;
        return text
            .lines()
            .enumerate()
            .filter(|(_, line)| !line.trim().is_empty())
            .map(|(n, line)| {
                let bad = |detail: &str| BuildError::Input {
                    path: manifest.clone(),
                    detail: format!("line {}: {detail}", n + 1),
                };
                let row: serde_json::Value = serde_json::from_str(line).map_err(|e| bad(&e.to_string()))?;
                let field = |key: &str| row.get(key).and_then(|v| v.as_str());
                let path = field("path").ok_or_else(|| bad("no `path`"))?;
                let id = field("id").map_or_else(
                    || path.rsplit_once('.').map_or(path, |(stem, _)| stem).to_string(),
                    str::to_string,
                );
                Ok(Pending {
                    group: source_group(&id, field("source"), field("family")),
                    license: field("license").unwrap_or("unknown").to_string(),
                    origin: Origin::File(dir.join(path)),
                    id,
                })
            })
            .collect();
    }
    let mut files = Vec::new();
    collect_assets(dir, &mut files)?;
    Ok(files
        .into_iter()
        .map(|path| {
            let relative = path.strip_prefix(dir).unwrap_or(&path).with_extension("");
            let id = relative.to_string_lossy().replace('\\', "/");
            Pending {
                group: source_group(&id, None, None),
                id,
                license: "unknown".into(),
                origin: Origin::File(path),
            }
        })
        .collect())
}

fn collect_assets(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), BuildError> {
    let io = |source| BuildError::Io { path: dir.to_path_buf(), source };
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io)?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()
        .map_err(io)?;
    entries.sort();
    for path in entries {
        if path.is_dir() {
            collect_assets(&path, out)?;
        } else if matches!(path.extension().and_then(|e| e.to_str()), Some("glb" | "gltf")) {
            out.push(path);
        }
    }
    Ok(())
}

/// The source's asset and content hash.
fn load(origin: &Origin) -> Result<(RiggedAsset, u64), String> {
    match origin {
        Origin::File(path) => {
            let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
            let asset = asset::load(path).map_err(|e| e.to_string())?;
            Ok((asset, fnv1a(bytes)))
        }
        Origin::Synth { family, seed } => {
            let options = SynthOptions::default();
            let creature = synth::generate(*family, *seed, &options).map_err(|e| e.to_string())?;
            let recipe = format!("synth {} {seed} {}", family.name(), options.resolution);
            Ok((creature.asset, fnv1a(recipe.into_bytes())))
        }
    }
}

/// The manifest rows of a dataset folder (`manifest.jsonl` and any shard manifests), in file order.
pub fn read_manifests(dir: &Path) -> Result<Vec<serde_json::Value>, BuildError> {
    let io = |path: &Path, source| BuildError::Io { path: path.to_path_buf(), source };
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            name.starts_with("manifest") && name.ends_with(".jsonl")
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(BuildError::Input {
            path: dir.to_path_buf(),
            detail: "no manifest.jsonl: not a dataset folder".into(),
        });
    }
    let mut rows = Vec::new();
    for file in files {
        let text = std::fs::read_to_string(&file).map_err(|e| io(&file, e))?;
        for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            rows.push(serde_json::from_str(line).map_err(|e| BuildError::Input {
                path: file.clone(),
                detail: format!("line {}: {e}", n + 1),
            })?);
        }
    }
    Ok(rows)
}
