//! OpenEXR encoding of [`DepthMap`] (the file form is documented on the parent module).

use std::collections::HashMap;
use std::path::Path;

use exr::prelude::*;
use glam::DVec3;
use std::result::Result;

use super::{attr, bad_attr, channel, DepthMap, DepthMapError, Extras};

/// Errors while the temporary file is being produced, before they get the user's path.
enum WriteFail {
    Io(std::io::Error),
    Exr(exr::error::Error),
}

impl From<std::io::Error> for WriteFail {
    fn from(e: std::io::Error) -> Self {
        WriteFail::Io(e)
    }
}

fn exr_error(path: &Path, e: exr::error::Error) -> DepthMapError {
    match e {
        exr::error::Error::Io(source) => DepthMapError::Io {
            path: path.to_path_buf(),
            source,
        },
        other => DepthMapError::Exr {
            path: path.to_path_buf(),
            message: other.to_string(),
        },
    }
}

fn v3f(v: DVec3) -> AttributeValue {
    AttributeValue::FloatVec3((v.x as f32, v.y as f32, v.z as f32))
}

/// `progress` is called with the fraction written so far, in [0, 1].
pub(super) fn write(
    map: &DepthMap,
    extras: &Extras,
    path: &Path,
    progress: &mut dyn FnMut(f64),
) -> Result<(), DepthMapError> {
    map.validate(path)?;
    if let Some((name, v)) = extras.channels.iter().find(|(_, v)| v.len() != map.z.len()) {
        return Err(DepthMapError::Shape {
            path: path.to_path_buf(),
            message: format!(
                "extra channel `{name}` has {} samples for {} pixels",
                v.len(),
                map.z.len()
            ),
        });
    }

    let column = |k: usize| map.normal.iter().map(|n| n[k]).collect::<Vec<f32>>();
    let mut list = vec![
        AnyChannel::new(channel::Z, FlatSamples::F32(map.z.clone())),
        AnyChannel::new(channel::NX, FlatSamples::F32(column(0))),
        AnyChannel::new(channel::NY, FlatSamples::F32(column(1))),
        AnyChannel::new(channel::NZ, FlatSamples::F32(column(2))),
    ];
    if map.caps() > 0 {
        let flags = map.cap.iter().map(|&c| u32::from(c)).collect();
        list.push(AnyChannel::new(channel::CAP, FlatSamples::U32(flags)));
    }
    for (name, v) in &extras.channels {
        list.push(AnyChannel::new(name.as_str(), FlatSamples::F32(v.clone())));
    }
    let channels = SmallVec::from_vec(list);

    let mut attributes = LayerAttributes::default();
    let other = &mut attributes.other;
    let mut put = |name: &str, value: AttributeValue| {
        other.insert(Text::from(name), value);
    };
    put(attr::PIXEL_SIZE, AttributeValue::F32(map.pixel_size as f32));
    put(attr::ORIGIN, v3f(map.origin));
    put(attr::RIGHT, v3f(map.right));
    put(attr::DOWN, v3f(map.down));
    put(attr::VIEW, v3f(map.view));
    put(attr::ISO, AttributeValue::F32(map.iso));
    put(attr::TOLERANCE, AttributeValue::F32(map.tolerance));
    let interpolant = Text::new_or_none(&map.interpolant)
        .ok_or_else(|| bad_attr(path, attr::INTERPOLANT, "cannot be stored as EXR text"))?;
    put(attr::INTERPOLANT, AttributeValue::Text(interpolant));
    for (name, v) in &extras.floats {
        put(name, AttributeValue::F32(*v));
    }
    for (name, v) in &extras.texts {
        let t = Text::new_or_none(v).ok_or_else(|| DepthMapError::Shape {
            path: path.to_path_buf(),
            message: format!("attribute `{name}` cannot be stored as EXR text"),
        })?;
        put(name, AttributeValue::Text(t));
    }

    let encoding = Encoding {
        compression: Compression::ZIP16,
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    let layer = Layer::new(
        (map.width, map.height),
        attributes,
        encoding,
        AnyChannels::sort(channels),
    );
    let image = Image::from_layer(layer);

    crate::fsutil::write_atomic_path(path, |tmp| {
        image
            .write()
            .on_progress(&mut *progress)
            .to_file(tmp)
            .map_err(|e| match e {
                exr::error::Error::Io(io) => WriteFail::Io(io),
                other => WriteFail::Exr(other),
            })
    })
    .map_err(|e| match e {
        WriteFail::Io(source) => DepthMapError::Io {
            path: path.to_path_buf(),
            source,
        },
        WriteFail::Exr(e) => exr_error(path, e),
    })
}

/// Looks an attribute up in the layer header first, then in the image header (other writers
/// may put custom attributes in either).
struct Attributes<'a> {
    path: &'a Path,
    layer: &'a HashMap<Text, AttributeValue>,
    image: &'a HashMap<Text, AttributeValue>,
}

impl Attributes<'_> {
    fn get(&self, name: &'static str) -> Result<&AttributeValue, DepthMapError> {
        let key = Text::from(name);
        self.layer
            .get(&key)
            .or_else(|| self.image.get(&key))
            .ok_or_else(|| DepthMapError::MissingAttribute {
                path: self.path.to_path_buf(),
                name,
            })
    }

    fn f32(&self, name: &'static str) -> Result<f32, DepthMapError> {
        match self.get(name)? {
            AttributeValue::F32(v) => Ok(*v),
            AttributeValue::F64(v) => Ok(*v as f32),
            other => Err(bad_attr(
                self.path,
                name,
                format!("expected a float, found {other:?}"),
            )),
        }
    }

    fn v3(&self, name: &'static str) -> Result<DVec3, DepthMapError> {
        match self.get(name)? {
            AttributeValue::FloatVec3((x, y, z)) => Ok(DVec3::new(*x as f64, *y as f64, *z as f64)),
            other => Err(bad_attr(
                self.path,
                name,
                format!("expected a v3f, found {other:?}"),
            )),
        }
    }

    fn text(&self, name: &'static str) -> Result<String, DepthMapError> {
        match self.get(name)? {
            AttributeValue::Text(t) => Ok(t.to_string()),
            other => Err(bad_attr(
                self.path,
                name,
                format!("expected text, found {other:?}"),
            )),
        }
    }
}

pub(super) fn read(path: &Path) -> Result<(DepthMap, Extras), DepthMapError> {
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(|e| exr_error(path, e))?;
    let layer = &image.layer_data;
    let width = layer.size.width();
    let height = layer.size.height();

    let attrs = Attributes {
        path,
        layer: &layer.attributes.other,
        image: &image.attributes.other,
    };
    let pixel_size = attrs.f32(attr::PIXEL_SIZE)? as f64;
    let origin = attrs.v3(attr::ORIGIN)?;
    let right = attrs.v3(attr::RIGHT)?;
    let down = attrs.v3(attr::DOWN)?;
    let view = attrs.v3(attr::VIEW)?;
    let iso = attrs.f32(attr::ISO)?;
    let interpolant = attrs.text(attr::INTERPOLANT)?;
    let tolerance = attrs.f32(attr::TOLERANCE)?;

    let samples = |name: &'static str| -> Result<&Vec<f32>, DepthMapError> {
        let found = layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name == *name)
            .ok_or_else(|| DepthMapError::MissingChannel {
                path: path.to_path_buf(),
                name,
            })?;
        let bad = |message: String| DepthMapError::BadChannel {
            path: path.to_path_buf(),
            name,
            message,
        };
        match &found.sample_data {
            FlatSamples::F32(v) if v.len() == width * height => Ok(v),
            FlatSamples::F32(v) => Err(bad(format!(
                "{} samples for {width} x {height} pixels",
                v.len()
            ))),
            FlatSamples::F16(_) => {
                Err(bad("16-bit samples; a depth-map needs 32-bit float".into()))
            }
            FlatSamples::U32(_) => {
                Err(bad("integer samples; a depth-map needs 32-bit float".into()))
            }
        }
    };
    let z = samples(channel::Z)?.clone();
    let (nx, ny, nz) = (
        samples(channel::NX)?,
        samples(channel::NY)?,
        samples(channel::NZ)?,
    );
    let normal = (0..width * height)
        .map(|i| [nx[i], ny[i], nz[i]])
        .collect::<Vec<_>>();
    let cap = match layer
        .channel_data
        .list
        .iter()
        .find(|c| c.name == *channel::CAP)
    {
        None => Vec::new(),
        Some(found) => match &found.sample_data {
            FlatSamples::U32(v) if v.len() == width * height => v.iter().map(|&f| f != 0).collect(),
            _ => {
                return Err(DepthMapError::BadChannel {
                    path: path.to_path_buf(),
                    name: channel::CAP,
                    message: format!(
                        "want one 32-bit unsigned flag per pixel ({width} x {height})"
                    ),
                })
            }
        },
    };

    let map = DepthMap {
        width,
        height,
        z,
        normal,
        cap,
        pixel_size,
        origin,
        right,
        down,
        view,
        iso,
        interpolant,
        tolerance,
    };
    map.validate(path)?;

    // Anything beyond the file form: `isomill:` attributes and channels other stages added.
    let known_attr = [
        attr::PIXEL_SIZE,
        attr::ORIGIN,
        attr::RIGHT,
        attr::DOWN,
        attr::VIEW,
        attr::ISO,
        attr::INTERPOLANT,
        attr::TOLERANCE,
    ];
    let mut extras = Extras::default();
    let mut named: Vec<_> = layer.attributes.other.iter().collect();
    named.sort_by_key(|(k, _)| k.to_string());
    for (k, v) in named {
        let k = k.to_string();
        if !k.starts_with("isomill:") || known_attr.contains(&k.as_str()) {
            continue;
        }
        match v {
            AttributeValue::F32(x) => extras.floats.push((k, *x)),
            AttributeValue::Text(t) => extras.texts.push((k, t.to_string())),
            _ => {}
        }
    }
    let known_channel = [channel::Z, channel::NX, channel::NY, channel::NZ];
    for c in &layer.channel_data.list {
        let name = c.name.to_string();
        if known_channel.contains(&name.as_str()) {
            continue;
        }
        if let FlatSamples::F32(v) = &c.sample_data {
            if v.len() == width * height {
                extras.channels.push((name, v.clone()));
            }
        }
    }
    Ok((map, extras))
}
