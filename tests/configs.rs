//! Every shipped configuration parses and validates.

use anticipate_core::config::PipelineConfig;

#[test]
fn shipped_configs_validate() {
    for f in ["pipeline.toml", "deploy/lab.toml", "deploy/redundant/lab.toml"] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(f);
        let text = std::fs::read_to_string(&path).unwrap();
        let cfg = PipelineConfig::from_toml_str(&text, f).unwrap_or_else(|e| panic!("{e}"));
        assert!(cfg.world_from_sensor(&cfg.capture.sensor).is_some());
    }
}
