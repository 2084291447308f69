//! The JSON Schemas embedded in every log (see `schemas/README.md`).

/// `(schema name, JSON Schema text)` for every channel's message type.
pub const SCHEMAS: &[(&str, &str)] = &[
    (
        "rad.Reading",
        include_str!("../../schemas/rad/Reading.json"),
    ),
    (
        "rad.RejectedInput",
        include_str!("../../schemas/rad/RejectedInput.json"),
    ),
    (
        "rad.Candidates",
        include_str!("../../schemas/rad/Candidates.json"),
    ),
    (
        "rad.Sources",
        include_str!("../../schemas/rad/Sources.json"),
    ),
    ("rad.Stats", include_str!("../../schemas/rad/Stats.json")),
    (
        "rad.ParamChange",
        include_str!("../../schemas/rad/ParamChange.json"),
    ),
    (
        "rad.Command",
        include_str!("../../schemas/rad/Command.json"),
    ),
    (
        "foxglove.PoseInFrame",
        include_str!("../../schemas/foxglove/PoseInFrame.json"),
    ),
    (
        "foxglove.PosesInFrame",
        include_str!("../../schemas/foxglove/PosesInFrame.json"),
    ),
    (
        "foxglove.PointCloud",
        include_str!("../../schemas/foxglove/PointCloud.json"),
    ),
    (
        "foxglove.Grid",
        include_str!("../../schemas/foxglove/Grid.json"),
    ),
    (
        "foxglove.SceneUpdate",
        include_str!("../../schemas/foxglove/SceneUpdate.json"),
    ),
    (
        "foxglove.Log",
        include_str!("../../schemas/foxglove/Log.json"),
    ),
    (
        "foxglove.LocationFix",
        include_str!("../../schemas/foxglove/LocationFix.json"),
    ),
];

/// Every channel: topic and message type.
pub const CHANNELS: &[(&str, &str)] = &[
    ("/rad/reading", "rad.Reading"),
    ("/rad/rejected", "rad.RejectedInput"),
    ("/robot/pose", "foxglove.PoseInFrame"),
    // Geographic readings only: the detector's fix, for Foxglove's Map panel.
    ("/robot/fix", "foxglove.LocationFix"),
    ("/robot/path", "foxglove.PosesInFrame"),
    ("/estimator/particles", "foxglove.PointCloud"),
    ("/estimator/heatmap", "foxglove.Grid"),
    // Ground surveys whose map was fitted: intensity and its sd per cell.
    ("/estimator/contamination", "foxglove.Grid"),
    ("/estimator/candidates", "foxglove.SceneUpdate"),
    ("/estimator/candidates_raw", "rad.Candidates"),
    ("/estimator/resolved", "rad.Sources"),
    ("/estimator/stats", "rad.Stats"),
    ("/console/params", "rad.ParamChange"),
    ("/console/commands", "rad.Command"),
    ("/console/log", "foxglove.Log"),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_is_json_named_as_its_channel_type() {
        for (name, text) in SCHEMAS {
            let v: serde_json::Value =
                serde_json::from_str(text).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(v["title"].as_str(), Some(*name));
        }
        for (_, ty) in CHANNELS {
            assert!(SCHEMAS.iter().any(|(n, _)| n == ty), "{ty} has no schema");
        }
    }
}
