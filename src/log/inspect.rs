//! `radloc inspect LOG.mcap`: what a log holds, finished or cut, as text.

use std::path::Path;

/// `radloc inspect LOG.mcap`.
pub fn summary(path: &Path) -> anyhow::Result<String> {
    use std::fmt::Write as _;
    let log = crate::log::reader::read_log(path, &|t| {
        t == "/estimator/resolved" || t == "/console/params"
    })?;
    let mut s = String::new();
    let state = if log.complete {
        "complete".to_string()
    } else {
        format!(
            "INCOMPLETE (the writer did not finish it): read {}",
            log.stopped.clone().unwrap_or_default()
        )
    };
    let _ = writeln!(s, "{}: {} bytes, {state}", path.display(), log.bytes);
    for (name, meta) in &log.metadata {
        // The run's record names its headline keys (the rest are every parameter); the
        // others, such as `geo`, are short and shown whole.
        let keys: Vec<&str> = if name == "radloc" {
            vec!["mission", "seed", "radloc_version"]
        } else {
            meta.keys().map(String::as_str).collect()
        };
        let shown: Vec<String> = keys
            .iter()
            .filter_map(|k| meta.get(*k).map(|v| format!("{k} {v}")))
            .collect();
        let _ = writeln!(s, "metadata {name}: {}", shown.join(", "));
    }
    for (name, data) in &log.attachments {
        let _ = writeln!(s, "attachment {name} ({} bytes)", data.len());
    }
    let _ = writeln!(
        s,
        "{:<28} {:<22} {:>8} {:>10} {:>10}",
        "channel", "schema", "messages", "first (s)", "last (s)"
    );
    let secs = |t: Option<u64>| t.map_or("-".to_string(), |t| format!("{:.1}", t as f64 / 1e9));
    for (topic, c) in &log.channels {
        let _ = writeln!(
            s,
            "{topic:<28} {:<22} {:>8} {:>10} {:>10}",
            c.schema,
            c.count,
            secs(c.first_time),
            secs(c.last_time)
        );
    }
    let resolved = log
        .messages
        .iter()
        .rev()
        .find(|m| m.topic == "/estimator/resolved");
    match resolved.and_then(|m| serde_json::from_slice::<serde_json::Value>(&m.data).ok()) {
        Some(v) => {
            let list = v["sources"].as_array().cloned().unwrap_or_default();
            let _ = writeln!(s, "resolved sources at the end: {}", list.len());
            for src in list {
                let p = &src["position"];
                let _ = writeln!(
                    s,
                    "  ({:.2}, {:.2}) {:.1} uCi, c_k {:.2}",
                    p[0].as_f64().unwrap_or(f64::NAN),
                    p[1].as_f64().unwrap_or(f64::NAN),
                    src["strength_uci"].as_f64().unwrap_or(f64::NAN),
                    src["confidence"].as_f64().unwrap_or(f64::NAN)
                );
            }
        }
        None => {
            let _ = writeln!(s, "resolved sources at the end: none recorded");
        }
    }
    let changes: Vec<_> = log
        .messages
        .iter()
        .filter(|m| m.topic == "/console/params")
        .collect();
    let _ = writeln!(s, "parameter changes: {}", changes.len());
    for m in changes {
        if let Ok(v) = serde_json::from_slice::<serde_json::Value>(&m.data) {
            let _ = writeln!(
                s,
                "  t {:.1} s (step {}): {} {} -> {}",
                m.log_time as f64 / 1e9,
                v["at"],
                v["name"].as_str().unwrap_or("?"),
                v["old"],
                v["new"]
            );
        }
    }
    Ok(s)
}
