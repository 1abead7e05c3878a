//! `rigel eval --pred DIR [--pred DIR ...] --gt DIR [--json FILE] [--markdown FILE]`: every rig metric of
//! each prediction directory against the reference directory (protocol in `rigel::rig::evaluate`).
//!
//! Files are matched by their path relative to the directory (then by bare file name). Categories come from
//! `manifest.jsonl` in the reference directory (`path` and `category` per line), else the first folder. The
//! JSON report has, per method, the per-asset metrics, the mean over assets of every metric (over assets
//! where it could be computed), the failure count per metric, and the means per category. Output files are
//! written atomically.

use super::CliResult;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use rigel::asset::{load, write_atomic};
use rigel::rig::evaluate::{evaluate_asset, AssetMetrics};
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Directory of predictions; repeat to compare several methods side by side.
    #[arg(long, required = true)]
    pred: Vec<PathBuf>,
    /// Directory of reference assets.
    #[arg(long)]
    gt: PathBuf,
    /// Write the JSON report here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the Markdown tables here.
    #[arg(long)]
    markdown: Option<PathBuf>,
}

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

/// Mean of every numeric key over the rows where it is a number, and the count of rows where it is not.
fn summarise(rows: &[&Map<String, Value>], keys: &[String]) -> (Map<String, Value>, Map<String, Value>) {
    let (mut mean, mut failures) = (Map::new(), Map::new());
    for key in keys {
        let values: Vec<f64> = rows.iter().filter_map(|r| r.get(key).and_then(Value::as_f64)).collect();
        let m = if values.is_empty() {
            Value::Null
        } else {
            json!(values.iter().sum::<f64>() / values.len() as f64)
        };
        mean.insert(key.clone(), m);
        failures.insert(key.clone(), json!(rows.len() - values.len()));
    }
    (mean, failures)
}

fn cell(value: &Value) -> String {
    value.as_f64().map_or("-".to_string(), |v| format!("{v:.4}"))
}

pub fn run(args: Args) -> CliResult {
    let mut files = Vec::new();
    asset_files(&args.gt, &args.gt, &mut files)
        .map_err(|e| format!("cannot list {}: {e}", args.gt.display()))?;
    if files.is_empty() {
        return Err(format!("no .glb or .gltf files under {}", args.gt.display()).into());
    }
    for dir in &args.pred {
        if !dir.is_dir() {
            return Err(format!("{} is not a directory", dir.display()).into());
        }
    }
    let category_of = categories(&args.gt);
    let progress = ProgressBar::new((files.len() * args.pred.len()) as u64);
    progress.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} {msg}").unwrap_or(ProgressStyle::default_bar()),
    );

    let mut methods = Vec::new();
    let mut markdown = String::new();
    let numeric_keys: Vec<String> = serde_json::to_value(AssetMetrics::default())?
        .as_object()
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    let mut summary_rows = Vec::new();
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
                let gt_path = args.gt.join(relative);
                let mut pred_path = pred_dir.join(relative);
                if !pred_path.exists() {
                    pred_path = pred_dir.join(relative.file_name().unwrap_or_default());
                }
                let result = match (load(&gt_path), load(&pred_path)) {
                    (Ok(gt), Ok(pred)) => Ok(evaluate_asset(&pred, &gt)),
                    (Err(e), _) => Err(format!("reference: {e}")),
                    (_, Err(e)) => Err(format!("prediction: {e}")),
                };
                match result {
                    Ok(metrics) => {
                        if let Ok(Value::Object(m)) = serde_json::to_value(metrics) {
                            row.extend(m);
                        }
                    }
                    Err(e) => {
                        row.insert("error".into(), json!(e));
                    }
                }
                progress.inc(1);
                row
            })
            .collect();
        let all: Vec<&Map<String, Value>> = rows.iter().collect();
        let (mean, failures) = summarise(&all, &numeric_keys);
        let mut per_category = Map::new();
        let names: std::collections::BTreeSet<String> =
            rows.iter().filter_map(|r| r["category"].as_str().map(str::to_string)).collect();
        for name in names {
            let members: Vec<&Map<String, Value>> =
                rows.iter().filter(|r| r["category"] == json!(name)).collect();
            let (m, _) = summarise(&members, &numeric_keys);
            per_category.insert(name, json!({ "assets": members.len(), "mean": m }));
        }
        let errors = rows.iter().filter(|r| r.contains_key("error")).count();
        summary_rows.push((pred_dir.display().to_string(), mean.clone(), errors, per_category.clone()));
        methods.push(json!({
            "pred": pred_dir.display().to_string(),
            "assets": rows.len(),
            "unreadable": errors,
            "mean": mean,
            "failures": failures,
            "per_category": per_category,
            "per_asset": rows,
        }));
    }
    progress.finish_and_clear();

    let header =
        format!("| method | {} |\n|---|{}\n", TABLE_KEYS.join(" | "), "---|".repeat(TABLE_KEYS.len()));
    markdown.push_str("## Mean over assets\n\n");
    markdown.push_str(&header);
    for (name, mean, _, _) in &summary_rows {
        let cells: Vec<String> = TABLE_KEYS.iter().map(|k| cell(&mean[*k])).collect();
        markdown.push_str(&format!("| {name} | {} |\n", cells.join(" | ")));
    }
    markdown.push_str("\n## Per category\n\n");
    markdown.push_str(&format!(
        "| category | assets | method | {} |\n|---|---|---|{}\n",
        TABLE_KEYS.join(" | "),
        "---|".repeat(TABLE_KEYS.len())
    ));
    if let Some((_, _, _, first)) = summary_rows.first() {
        for category in first.keys() {
            for (name, _, _, per_category) in &summary_rows {
                let entry = &per_category[category];
                let cells: Vec<String> = TABLE_KEYS.iter().map(|k| cell(&entry["mean"][*k])).collect();
                markdown.push_str(&format!(
                    "| {category} | {} | {name} | {} |\n",
                    entry["assets"],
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

    println!("{:<40}{}", "method", TABLE_KEYS.map(|k| format!(" {k:>15}")).join(""));
    for (name, mean, errors, _) in &summary_rows {
        let cells: String = TABLE_KEYS.iter().map(|k| format!(" {:>15}", cell(&mean[*k]))).collect();
        println!("{name:<40}{cells}");
        if *errors > 0 {
            println!("  ({errors} assets could not be read; see the JSON report)");
        }
    }
    let report = json!({ "gt": args.gt.display().to_string(), "methods": methods });
    if let Some(path) = &args.json {
        write_atomic(path, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    if let Some(path) = &args.markdown {
        write_atomic(path, markdown.as_bytes())?;
    }
    Ok(())
}
