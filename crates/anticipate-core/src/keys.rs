//! Zenoh key expressions: `anticipate/<site>/<sensor>/<body>/<stream>` for data,
//! `anticipate/<site>/@health/<stage>/<instance>` for stage health (a verbatim `@` chunk, so data
//! wildcards never match it), `anticipate/<site>/@stages/<stage>/<instance>` for liveliness tokens.

use std::fmt;

pub const ROOT: &str = "anticipate";

/// The data streams, one per pipeline arrow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    Skeleton,
    Pose,
    Forecast,
    /// The forecasts' mean and variance alone, published ahead of the sampled futures
    /// (`predict.mean_first`): what intent scores, at a fraction of the sampled ones' cost.
    ForecastMean,
    Intent,
    Occupancy,
    Voxels,
}

impl Stream {
    pub const ALL: [Stream; 7] = [
        Stream::Skeleton,
        Stream::Pose,
        Stream::Forecast,
        Stream::ForecastMean,
        Stream::Intent,
        Stream::Occupancy,
        Stream::Voxels,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            Stream::Skeleton => "skeleton",
            Stream::Pose => "pose",
            Stream::Forecast => "forecast",
            Stream::ForecastMean => "forecast_mean",
            Stream::Intent => "intent",
            Stream::Occupancy => "occupancy",
            Stream::Voxels => "voxels",
        }
    }
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == s)
    }
}

impl fmt::Display for Stream {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Where a data message comes from: one sensor, one tracked body.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Source {
    pub sensor: String,
    pub body: String,
}

/// Builds and parses the keys of one site.
#[derive(Debug, Clone)]
pub struct Keys {
    site: String,
}

impl Keys {
    pub fn new(site: &str) -> Result<Self, String> {
        check_chunk(site)?;
        Ok(Self { site: site.to_string() })
    }
    pub fn site(&self) -> &str {
        &self.site
    }
    pub fn data(&self, src: &Source, stream: Stream) -> String {
        format!("{ROOT}/{}/{}/{}/{}", self.site, src.sensor, src.body, stream)
    }
    /// Every body of every sensor on one stream.
    pub fn all(&self, stream: Stream) -> String {
        format!("{ROOT}/{}/*/*/{}", self.site, stream)
    }
    /// Speed and separation monitoring for the whole site.
    pub fn safety(&self) -> String {
        format!("{ROOT}/{}/safety", self.site)
    }
    /// The live comparison of forecast variants (`anticipate compare`).
    pub fn compare(&self) -> String {
        format!("{ROOT}/{}/compare", self.site)
    }
    /// What the robot side declares: `targets`, `zones`, `robot`.
    pub fn scene(&self, what: &str) -> String {
        format!("{ROOT}/{}/scene/{what}", self.site)
    }
    pub fn health(&self, stage: &str, instance: &str) -> String {
        format!("{ROOT}/{}/@health/{stage}/{instance}", self.site)
    }
    pub fn all_health(&self) -> String {
        format!("{ROOT}/{}/@health/**", self.site)
    }
    pub fn liveliness(&self, stage: &str, instance: &str) -> String {
        format!("{ROOT}/{}/@stages/{stage}/{instance}", self.site)
    }
    pub fn all_liveliness(&self) -> String {
        format!("{ROOT}/{}/@stages/**", self.site)
    }
    /// The (stage, instance) of a liveliness (`@stages`) or health (`@health`) key of this site.
    pub fn stage_instance(&self, key: &str) -> Option<(String, String)> {
        match key.split('/').collect::<Vec<_>>().as_slice() {
            [root, site, meta, stage, instance]
                if *root == ROOT && *site == self.site && (*meta == "@stages" || *meta == "@health") =>
            {
                Some((stage.to_string(), instance.to_string()))
            }
            _ => None,
        }
    }

    /// Parses a data key of this site into its source and stream; a variant key (a shadow
    /// candidate's, `…/<stream>/<variant>`) parses too, its variant given by [`Keys::variant`].
    pub fn parse(&self, key: &str) -> Result<(Source, Stream), String> {
        let parts: Vec<&str> = key.split('/').collect();
        match parts.as_slice() {
            [root, site, sensor, body, stream, rest @ ..] if *root == ROOT && *site == self.site && rest.len() <= 1 => {
                if let Some(long) = [sensor, body].into_iter().chain(rest).find(|c| c.len() > MAX_CHUNK_BYTES) {
                    let shown: String = key.chars().take(120).collect();
                    return Err(format!(
                        "key `{shown}…`: a name of {} bytes, longer than {MAX_CHUNK_BYTES}",
                        long.len()
                    ));
                }
                let stream =
                    Stream::from_name(stream).ok_or_else(|| format!("key `{key}`: unknown stream `{stream}`"))?;
                Ok((Source { sensor: sensor.to_string(), body: body.to_string() }, stream))
            }
            _ => {
                Err(format!("key `{key}` is not of the form {ROOT}/{}/<sensor>/<body>/<stream>[/<variant>]", self.site))
            }
        }
    }

    /// A shadow candidate's data key: `anticipate/<site>/<sensor>/<body>/<stream>/<variant>`.
    /// Robot-facing stages subscribe to `…/<stream>` alone, so they never see it unless told to
    /// consume that variant (`scene/variant`).
    pub fn data_variant(&self, src: &Source, stream: Stream, variant: Option<&str>) -> String {
        match variant {
            Some(v) => format!("{}/{v}", self.data(src, stream)),
            None => self.data(src, stream),
        }
    }

    /// Every body of every sensor on one stream of one variant (`None`: the live stream).
    pub fn all_variant(&self, stream: Stream, variant: Option<&str>) -> String {
        match variant {
            Some(v) => format!("{}/{v}", self.all(stream)),
            None => self.all(stream),
        }
    }

    /// Every variant of a stream, the live one included (`…/<stream>/**` matches both).
    pub fn all_variants(&self, stream: Stream) -> String {
        format!("{}/**", self.all(stream))
    }

    /// The variant chunk of a data key, if it has one.
    pub fn variant<'k>(&self, key: &'k str) -> Option<&'k str> {
        let mut parts = key.splitn(6, '/');
        parts.nth(5)
    }
}

/// The longest site, sensor or body name: ids, not payloads (and well inside the binary
/// messages' 65535-byte strings).
pub const MAX_CHUNK_BYTES: usize = 128;

/// A single key chunk: non-empty, at most [`MAX_CHUNK_BYTES`], no separators or wildcards, not
/// verbatim (`@`).
pub fn check_chunk(s: &str) -> Result<(), String> {
    if s.is_empty() {
        return Err("must not be empty".into());
    }
    if s.len() > MAX_CHUNK_BYTES {
        return Err(format!("{} bytes, longer than the {MAX_CHUNK_BYTES} a name may have", s.len()));
    }
    if s.starts_with('@') {
        return Err(format!("`{s}` must not start with `@` (reserved for verbatim chunks)"));
    }
    if let Some(c) = s.chars().find(|c| matches!(c, '/' | '*' | '$' | '?' | '#') || c.is_whitespace()) {
        return Err(format!("`{s}` contains `{c}`, which a key chunk cannot hold"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn data_keys_round_trip() {
        let k = Keys::new("lab").unwrap();
        let src = Source { sensor: "kinect0".into(), body: "b1".into() };
        let key = k.data(&src, Stream::Forecast);
        assert_eq!(key, "anticipate/lab/kinect0/b1/forecast");
        assert_eq!(k.parse(&key).unwrap(), (src.clone(), Stream::Forecast));
        let shadow = k.data_variant(&src, Stream::Forecast, Some("cvae"));
        assert_eq!(k.parse(&shadow).unwrap(), (src, Stream::Forecast));
        assert_eq!((k.variant(&key), k.variant(&shadow)), (None, Some("cvae")));
        assert!(k.parse(&format!("{shadow}/extra")).is_err());
        assert!(k.parse("anticipate/other/a/b/pose").is_err());
        assert!(k.parse("anticipate/lab/a/b/nonsense").is_err());
    }

    #[test]
    fn stage_keys_name_stage_and_instance() {
        let k = Keys::new("lab").unwrap();
        let want = Some(("predict".to_string(), "pid7".to_string()));
        assert_eq!(k.stage_instance(&k.liveliness("predict", "pid7")), want);
        assert_eq!(k.stage_instance(&k.health("predict", "pid7")), want);
        assert_eq!(k.stage_instance("anticipate/other/@health/predict/pid7"), None);
        assert_eq!(k.stage_instance("anticipate/lab/cam0/b0/pose"), None);
        assert_eq!(k.stage_instance("anticipate/lab/@health/predict"), None);
    }

    #[test]
    fn chunks_reject_wildcards() {
        assert!(check_chunk("a*").is_err());
        assert!(check_chunk("@x").is_err());
        assert!(check_chunk("a/b").is_err());
        assert!(check_chunk("kinect-0_left").is_ok());
    }
}
