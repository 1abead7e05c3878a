//! `rigel eval --pred DIR [--pred DIR ...] --gt DIR [--json FILE] [--markdown FILE]`: every rig metric of
//! each prediction directory against the reference directory (protocol in `rigel::rig::evaluate`).
//! `rigel eval --pred DIR [--pred DIR ...] --motion DIR ...` instead poses each reference of the motion
//! directory through its own clips with the predicted and the reference weights and reports the vertex
//! error per clip, per asset and overall (protocol in `rigel::rig::motion`); a motion file
//! `<rigged id>__<roles>.glb` pairs with the prediction of its rigged asset `<rigged id>`.
//!
//! A prediction pairs with a reference by its path relative to the directory without the extension (then
//! by that path with `/` as `__`, as `tools/skin_only_eval.sh` names files, then by bare file stem), as
//! `.glb` or `.gltf`, so either format stands for the other. Categories come from
//! `manifest.jsonl` in the reference directory (`path` and `category` per line), else the first folder.
//!
//! Coverage is part of the result: a prediction that is missing, unreadable or unrigged (no skeleton or
//! no skin) is listed with its reason under `missing` and lowers `coverage` (scored / references); the
//! means are over the scored assets only, so they are read beside it. Any such prediction makes the command
//! fail (nothing written) unless `--allow-missing` is given; a method none of whose files pairs with a
//! reference always fails.
//!
//! The JSON report has, per method, the per-asset metrics, the mean over scored assets of every metric
//! (over assets where it could be computed), the failure count per metric (an asset that could not be
//! scored fails every metric), the count of assets where a metric does not apply (`ot_w1` where the
//! skeletons coincide and no transport was needed, explained under `notes`), and the means per category.
//! Output files are written atomically, before the table is printed.

use super::CliResult;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use rigel::asset::{load, write_atomic};
use rigel::rig::evaluate::{evaluate_asset, AssetMetrics, SkinAlignment};
use rigel::rig::motion::{motion_errors, rigged_id};
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Directory of predictions; repeat to compare several methods side by side.
    #[arg(long, required = true)]
    pred: Vec<PathBuf>,
    /// Directory of reference assets.
    #[arg(long, required_unless_present = "motion", conflicts_with = "motion")]
    gt: Option<PathBuf>,
    /// Directory of animated references (e.g. ../shared/data/motion): score skinning under their clips.
    #[arg(long)]
    motion: Option<PathBuf>,
    /// Write the JSON report here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the Markdown tables here.
    #[arg(long)]
    markdown: Option<PathBuf>,
    /// Report (and exit 0) even when predictions are missing or unusable; they lower `coverage`.
    #[arg(long)]
    allow_missing: bool,
}

/// Extensions a prediction may have, tried in this order.
const PREDICTION_EXTENSIONS: [&str; 2] = ["glb", "gltf"];

/// Per-asset facts that are not metrics: they get no mean and no failure count.
const DESCRIPTIVE_KEYS: [&str; 2] = ["skin_alignment", "weights_transferred"];

/// Metrics shown in the printed and Markdown tables, in order.
const TABLE_KEYS: [&str; 10] = [
    "j2j",
    "j2b",
    "b2b",
    "joint_iou",
    "skin_l1",
    "skin_l1_element",
    "skin_kl",
    "skin_precision",
    "skin_recall",
    "mesh_chamfer",
];

fn asset_files(dir: &Path, root: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    let mut entries: Vec<PathBuf> =
        std::fs::read_dir(dir)?.map(|e| e.map(|e| e.path())).collect::<Result<_, _>>()?;
    entries.sort();
    for path in entries {
        if path.is_dir() {
            asset_files(&path, root, out)?;
        } else if matches!(path.extension().and_then(|e| e.to_str()), Some("glb" | "gltf")) {
            out.push(path.strip_prefix(root).unwrap_or(&path).to_path_buf());
        }
    }
    Ok(())
}

fn categories(gt: &Path) -> BTreeMap<String, String> {
    let Ok(text) = std::fs::read_to_string(gt.join("manifest.jsonl")) else { return BTreeMap::new() };
    text.lines()
        .filter_map(|line| serde_json::from_str::<Value>(line).ok())
        .filter_map(|row| Some((row["path"].as_str()?.to_string(), row["category"].as_str()?.to_string())))
        .collect()
}

/// The prediction paired with reference `relative` (see the module docs), if there is one.
fn prediction_for(dir: &Path, relative: &Path) -> Option<PathBuf> {
    let bare = PathBuf::from(relative.file_name()?);
    let flat = PathBuf::from(relative.to_string_lossy().replace(['/', '\\'], "__"));
    [relative.to_path_buf(), flat, bare]
        .iter()
        .flat_map(|base| PREDICTION_EXTENSIONS.map(|ext| dir.join(base.with_extension(ext))))
        .find(|path| path.is_file())
}

/// Per-metric figures over a method's rows.
struct Summary {
    /// Mean of every metric over the rows where it is a number (scored rows only, by construction).
    mean: Map<String, Value>,
    /// Rows where the metric applies but is not a number; a row that could not be scored fails them all.
    failures: Map<String, Value>,
    /// Scored rows where the metric is absent: it does not apply to them.
    not_applicable: Map<String, Value>,
}

fn summarise(rows: &[&Map<String, Value>], keys: &[String]) -> Summary {
    let mut summary = Summary { mean: Map::new(), failures: Map::new(), not_applicable: Map::new() };
    for key in keys {
        let applies = rows.iter().filter(|r| r.contains_key(key) || r.contains_key("error")).count();
        let values: Vec<f64> = rows.iter().filter_map(|r| r.get(key).and_then(Value::as_f64)).collect();
        let m = if values.is_empty() {
            Value::Null
        } else {
            json!(values.iter().sum::<f64>() / values.len() as f64)
        };
        summary.mean.insert(key.clone(), m);
        summary.failures.insert(key.clone(), json!(applies - values.len()));
        if applies < rows.len() {
            summary.not_applicable.insert(key.clone(), json!(rows.len() - applies));
        }
    }
    summary
}

/// One reference's row for one method: its metrics, or why the prediction could not be scored.
fn evaluate_row(gt_path: &Path, pred_dir: &Path, relative: &Path) -> Result<Map<String, Value>, String> {
    let gt = load(gt_path).map_err(|e| format!("reference unreadable: {e}"))?;
    let Some(pred_path) = prediction_for(pred_dir, relative) else {
        let stem = relative.with_extension("");
        return Err(format!("no prediction: none of {}.{{glb,gltf}} exists", pred_dir.join(stem).display()));
    };
    let pred = load(&pred_path).map_err(|e| format!("prediction unreadable: {e}"))?;
    let metrics = evaluate_asset(&pred, &gt).map_err(|e| format!("{}: {e}", pred_path.display()))?;
    let not_applicable = metrics.skin_alignment == Some(SkinAlignment::Index);
    let Ok(Value::Object(mut row)) = serde_json::to_value(metrics) else {
        return Err("the metrics do not serialise".into());
    };
    if not_applicable {
        row.remove("ot_w1");
    }
    row.insert("pred_file".into(), json!(pred_path.display().to_string()));
    Ok(row)
}

/// The scored fraction of `rows` as a JSON number (1 for none).
fn coverage(rows: &[&Map<String, Value>]) -> Value {
    let scored = rows.iter().filter(|r| !r.contains_key("error")).count();
    json!(if rows.is_empty() { 1.0 } else { scored as f64 / rows.len() as f64 })
}

fn cell(value: &Value) -> String {
    value.as_f64().map_or("-".to_string(), |v| format!("{v:.4}"))
}

/// Fails when predictions are missing or unusable, unless allowed; then warns about each.
fn check_missing(missing_lines: &[String], allow_missing: bool) -> CliResult {
    if !missing_lines.is_empty() && !allow_missing {
        return Err(format!(
            "{} predictions missing or unusable, so the means would not cover every reference (nothing \
             written; --allow-missing reports them with their coverage):\n  {}",
            missing_lines.len(),
            missing_lines.join("\n  ")
        )
        .into());
    }
    for line in missing_lines {
        errln!("warning: not scored: {line}");
    }
    Ok(())
}

/// The reference files under `root` (relative), and the prediction name each pairs by; errors when there
/// are none, or when a prediction directory is missing or pairs with none of them.
fn references(
    root: &Path,
    preds: &[PathBuf],
    key: fn(&Path) -> PathBuf,
) -> Result<Vec<(PathBuf, PathBuf)>, Box<dyn std::error::Error>> {
    let mut files = Vec::new();
    asset_files(root, root, &mut files).map_err(|e| format!("cannot list {}: {e}", root.display()))?;
    if files.is_empty() {
        return Err(format!("no .glb or .gltf files under {}", root.display()).into());
    }
    let files: Vec<(PathBuf, PathBuf)> = files.into_iter().map(|f| (key(&f), f)).collect();
    for dir in preds {
        if !dir.is_dir() {
            return Err(format!("{} is not a directory", dir.display()).into());
        }
        if !files.iter().any(|(name, _)| prediction_for(dir, name).is_some()) {
            return Err(format!(
                "no file in {} pairs with a reference in {}: a prediction pairs by its relative path (or \
                 that path with / as __, or its file name) without the extension, as .glb or .gltf (e.g. {} \
                 for {})",
                dir.display(),
                root.display(),
                dir.join(files[0].0.with_extension("glb")).display(),
                root.join(&files[0].1).display()
            )
            .into());
        }
    }
    Ok(files)
}

/// The x100 error figures of the motion report, in table order.
const MOTION_KEYS: [&str; 3] = ["mean", "p95", "max"];

/// One motion reference's row for one method: its errors, or why the prediction could not be scored.
fn motion_row(reference: &Path, pred_dir: &Path, id: &Path) -> Result<Map<String, Value>, String> {
    let reference = load(reference).map_err(|e| format!("reference unreadable: {e}"))?;
    let Some(pred_path) = prediction_for(pred_dir, id) else {
        return Err(format!("no prediction: none of {}.{{glb,gltf}} exists", pred_dir.join(id).display()));
    };
    let pred = load(&pred_path).map_err(|e| format!("prediction unreadable: {e}"))?;
    let errors = motion_errors(&pred, &reference).map_err(|e| format!("{}: {e}", pred_path.display()))?;
    let Ok(Value::Object(mut row)) = serde_json::to_value(errors) else {
        return Err("the errors do not serialise".into());
    };
    row.insert("pred_file".into(), json!(pred_path.display().to_string()));
    Ok(row)
}

fn motion_cells(row: &Value) -> String {
    MOTION_KEYS.map(|k| cell(&row[k])).join(" | ")
}

/// `--motion DIR`: see the module docs.
fn run_motion(args: &Args, motion: &Path) -> CliResult {
    let files = references(motion, &args.pred, rigged_id)?;
    let keys: Vec<String> = MOTION_KEYS.map(str::to_string).to_vec();
    let mut methods = Vec::new();
    let mut missing_lines = Vec::new();
    for pred_dir in &args.pred {
        let rows: Vec<Map<String, Value>> = files
            .par_iter()
            .map(|(id, relative)| {
                let mut row = Map::new();
                row.insert("asset".into(), json!(id.to_string_lossy().replace('\\', "/")));
                row.insert("motion_file".into(), json!(relative.to_string_lossy().replace('\\', "/")));
                match motion_row(&motion.join(relative), pred_dir, id) {
                    Ok(errors) => row.extend(errors),
                    Err(e) => {
                        row.insert("error".into(), json!(e));
                    }
                }
                row
            })
            .collect();
        let all: Vec<&Map<String, Value>> = rows.iter().collect();
        let summary = summarise(&all, &keys);
        let missing = missing_predictions(&rows, pred_dir, &mut missing_lines);
        let frames: u64 = rows.iter().filter_map(|r| r.get("frames").and_then(Value::as_u64)).sum();
        methods.push(json!({
            "pred": pred_dir.display().to_string(),
            "assets": rows.len(),
            "scored": rows.len() - missing.len(),
            "coverage": coverage(&all),
            "missing": missing,
            "frames": frames,
            "mean": summary.mean,
            "failures": summary.failures,
            "per_asset": rows,
        }));
    }
    check_missing(&missing_lines, args.allow_missing)?;

    let frames_rule = "every key time of each clip (the union over its channels)";
    let mut markdown = format!(
        "Vertex error x100 of the reference's longest side, predicted vs reference weights posed through \
         every clip; frames: {frames_rule}; p95: nearest rank over frames x vertices.\n\n## Mean over \
         scored assets\n\n| method | coverage | frames | mean | p95 | max |\n|---|---|---|---|---|---|\n"
    );
    for m in &methods {
        let (name, cover) = (m["pred"].as_str().unwrap_or(""), cell(&m["coverage"]));
        markdown.push_str(&format!(
            "| {name} | {cover} | {} | {} |\n",
            m["frames"],
            motion_cells(&m["mean"])
        ));
    }
    let mut per_asset = String::from("\n## Per asset\n\n| asset | method | frames | mean | p95 | max |\n");
    let mut per_clip =
        String::from("\n## Per clip\n\n| asset | clip | method | frames | mean | p95 | max |\n");
    per_asset.push_str("|---|---|---|---|---|---|\n");
    per_clip.push_str("|---|---|---|---|---|---|---|\n");
    for (k, (id, _)) in files.iter().enumerate() {
        for m in &methods {
            let (row, name) = (&m["per_asset"][k], m["pred"].as_str().unwrap_or(""));
            let frames = row.get("frames").map_or("-".to_string(), Value::to_string);
            per_asset.push_str(&format!(
                "| {} | {name} | {frames} | {} |\n",
                id.display(),
                motion_cells(row)
            ));
        }
        let clips = methods[0]["per_asset"][k]["clips"].as_array().map_or(0, Vec::len);
        for c in 0..clips {
            for m in &methods {
                let (clip, name) = (&m["per_asset"][k]["clips"][c], m["pred"].as_str().unwrap_or(""));
                let title = clip["clip"].as_str().unwrap_or("-");
                let frames = clip.get("frames").map_or("-".to_string(), Value::to_string);
                per_clip.push_str(&format!(
                    "| {} | {title} | {name} | {frames} | {} |\n",
                    id.display(),
                    motion_cells(clip)
                ));
            }
        }
    }
    markdown.push_str(&per_asset);
    markdown.push_str(&per_clip);
    if !missing_lines.is_empty() {
        markdown.push_str("\n## Not scored\n\n");
        missing_lines.iter().for_each(|line| markdown.push_str(&format!("- {line}\n")));
    }
    let report = json!({ "motion": motion.display().to_string(), "frames": frames_rule, "methods": methods });
    if let Some(path) = &args.json {
        write_atomic(path, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    if let Some(path) = &args.markdown {
        write_atomic(path, markdown.as_bytes())?;
    }
    outln!("{:<40} {:>9} {:>7} {:>9} {:>9} {:>9}", "method", "coverage", "frames", "mean", "p95", "max")?;
    for m in &methods {
        let cells: String = MOTION_KEYS.map(|k| format!(" {:>9}", cell(&m["mean"][k]))).concat();
        let name = m["pred"].as_str().unwrap_or("");
        outln!("{name:<40} {:>9} {:>7}{cells}", cell(&m["coverage"]), m["frames"])?;
    }
    Ok(())
}

pub fn run(args: Args) -> CliResult {
    if let Some(motion) = &args.motion {
        return run_motion(&args, motion);
    }
    let Some(gt) = &args.gt else { return Err("give --gt DIR or --motion DIR".into()) };
    let files: Vec<PathBuf> =
        references(gt, &args.pred, |f| f.to_path_buf())?.into_iter().map(|(_, f)| f).collect();
    let category_of = categories(gt);
    let progress = ProgressBar::new((files.len() * args.pred.len()) as u64);
    progress.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} {msg}").unwrap_or(ProgressStyle::default_bar()),
    );

    let mut methods = Vec::new();
    let mut markdown = String::new();
    let numeric_keys: Vec<String> = serde_json::to_value(AssetMetrics::default())?
        .as_object()
        .map(|m| m.keys().filter(|k| !DESCRIPTIVE_KEYS.contains(&k.as_str())).cloned().collect())
        .unwrap_or_default();
    let mut summary_rows = Vec::new();
    let mut missing_lines = Vec::new();
    for pred_dir in &args.pred {
        progress.set_message(pred_dir.display().to_string());
        let rows: Vec<Map<String, Value>> = files
            .par_iter()
            .map(|relative| {
                let name = relative.to_string_lossy().replace('\\', "/");
                let category = category_of
                    .get(&name)
                    .cloned()
                    .or_else(|| {
                        relative
                            .components()
                            .next()
                            .filter(|_| relative.components().count() > 1)
                            .map(|c| c.as_os_str().to_string_lossy().to_string())
                    })
                    .unwrap_or_else(|| "all".to_string());
                let mut row = Map::new();
                row.insert("asset".into(), json!(name));
                row.insert("category".into(), json!(category));
                match evaluate_row(&gt.join(relative), pred_dir, relative) {
                    Ok(metrics) => row.extend(metrics),
                    Err(e) => {
                        row.insert("error".into(), json!(e));
                    }
                }
                progress.inc(1);
                row
            })
            .collect();
        let scored = rows.iter().filter(|r| !r.contains_key("error")).count();
        let missing = missing_predictions(&rows, pred_dir, &mut missing_lines);
        let all: Vec<&Map<String, Value>> = rows.iter().collect();
        let summary = summarise(&all, &numeric_keys);
        let cover = coverage(&all);
        let mut per_category = Map::new();
        let names: std::collections::BTreeSet<String> =
            rows.iter().filter_map(|r| r["category"].as_str().map(str::to_string)).collect();
        for name in names {
            let members: Vec<&Map<String, Value>> =
                rows.iter().filter(|r| r["category"] == json!(name)).collect();
            per_category.insert(
                name,
                json!({
                    "assets": members.len(),
                    "coverage": coverage(&members),
                    "mean": summarise(&members, &numeric_keys).mean,
                }),
            );
        }
        let mut notes = Vec::new();
        if let Some(n) = summary.not_applicable.get("ot_w1") {
            notes.push(format!(
                "ot_w1 not computed for {n} assets: their skeletons coincide with the reference's, so weight \
                 columns correspond by joint index and no optimal transport is needed"
            ));
        }
        summary_rows.push((
            pred_dir.display().to_string(),
            summary.mean.clone(),
            cover.clone(),
            per_category.clone(),
        ));
        methods.push(json!({
            "pred": pred_dir.display().to_string(),
            "assets": rows.len(),
            "scored": scored,
            "coverage": cover,
            "missing": missing,
            "mean": summary.mean,
            "failures": summary.failures,
            "not_applicable": summary.not_applicable,
            "notes": notes,
            "per_category": per_category,
            "per_asset": rows,
        }));
    }
    progress.finish_and_clear();
    check_missing(&missing_lines, args.allow_missing)?;

    let header = format!(
        "| method | coverage | {} |\n|---|---|{}\n",
        TABLE_KEYS.join(" | "),
        "---|".repeat(TABLE_KEYS.len())
    );
    markdown.push_str("## Mean over scored assets\n\n");
    markdown.push_str(&header);
    for (name, mean, cover, _) in &summary_rows {
        let cells: Vec<String> = TABLE_KEYS.iter().map(|k| cell(&mean[*k])).collect();
        markdown.push_str(&format!("| {name} | {} | {} |\n", cell(cover), cells.join(" | ")));
    }
    markdown.push_str("\n## Per category\n\n");
    markdown.push_str(&format!(
        "| category | assets | method | coverage | {} |\n|---|---|---|---|{}\n",
        TABLE_KEYS.join(" | "),
        "---|".repeat(TABLE_KEYS.len())
    ));
    if let Some((_, _, _, first)) = summary_rows.first() {
        for category in first.keys() {
            for (name, _, _, per_category) in &summary_rows {
                let entry = &per_category[category];
                let cells: Vec<String> = TABLE_KEYS.iter().map(|k| cell(&entry["mean"][*k])).collect();
                markdown.push_str(&format!(
                    "| {category} | {} | {name} | {} | {} |\n",
                    entry["assets"],
                    cell(&entry["coverage"]),
                    cells.join(" | ")
                ));
            }
        }
    }
    markdown.push_str("\n## Per asset\n\n");
    markdown.push_str(&format!(
        "| asset | method | {} |\n|---|---|{}\n",
        TABLE_KEYS.join(" | "),
        "---|".repeat(TABLE_KEYS.len())
    ));
    for (k, relative) in files.iter().enumerate() {
        for method in &methods {
            let row = &method["per_asset"][k];
            let cells: Vec<String> = TABLE_KEYS.iter().map(|key| cell(&row[*key])).collect();
            markdown.push_str(&format!(
                "| {} | {} | {} |\n",
                relative.display(),
                method["pred"].as_str().unwrap_or(""),
                cells.join(" | ")
            ));
        }
    }
    if !missing_lines.is_empty() {
        markdown.push_str("\n## Not scored\n\n");
        for line in &missing_lines {
            markdown.push_str(&format!("- {line}\n"));
        }
    }
    let notes: Vec<String> = methods
        .iter()
        .flat_map(|m| {
            let name = m["pred"].as_str().unwrap_or("");
            m["notes"].as_array().into_iter().flatten().filter_map(Value::as_str).map(move |n| (name, n))
        })
        .map(|(name, note)| format!("- {name}: {note}\n"))
        .collect();
    if !notes.is_empty() {
        markdown.push_str("\n## Notes\n\n");
        markdown.push_str(&notes.concat());
    }

    let report = json!({ "gt": gt.display().to_string(), "methods": methods });
    if let Some(path) = &args.json {
        write_atomic(path, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    if let Some(path) = &args.markdown {
        write_atomic(path, markdown.as_bytes())?;
    }
    outln!("{:<40} {:>9}{}", "method", "coverage", TABLE_KEYS.map(|k| format!(" {k:>15}")).join(""))?;
    for (name, mean, cover, _) in &summary_rows {
        let cells: String = TABLE_KEYS.iter().map(|k| format!(" {:>15}", cell(&mean[*k]))).collect();
        outln!("{name:<40} {:>9}{cells}", cell(cover))?;
    }
    Ok(())
}

/// The rows that could not be scored, as `{asset, reason}` for the report; each is also added to
/// `lines` (what the run prints) with its prediction folder.
fn missing_predictions(rows: &[Map<String, Value>], pred_dir: &Path, lines: &mut Vec<String>) -> Vec<Value> {
    let missing: Vec<Value> = rows
        .iter()
        .filter(|r| r.contains_key("error"))
        .map(|r| json!({ "asset": r["asset"], "reason": r["error"] }))
        .collect();
    for m in &missing {
        let (asset, reason) = (m["asset"].as_str().unwrap_or(""), m["reason"].as_str().unwrap_or(""));
        lines.push(format!("{}: {asset}: {reason}", pred_dir.display()));
    }
    missing
}
