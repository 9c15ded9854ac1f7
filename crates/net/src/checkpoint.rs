//! safetensors checkpoints: every parameter and BatchNorm running statistic as an F32 tensor,
//! the full [`NetConfig`] (preset, input, output scaling) and the Adam step as JSON metadata.
//! A resumable checkpoint adds both Adam moments of every parameter (`<name>.adam_m`,
//! `<name>.adam_v`). Written to a temporary file in the same directory, synced, then renamed
//! (atomic).

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::{NetConfig, NetError, Regressor};

const FORMAT: &str = "mocap-net/1";

fn ck_err(path: &Path, message: impl Into<String>) -> NetError {
    NetError::Checkpoint { path: path.to_path_buf(), message: message.into() }
}

fn io_err(path: &Path, source: std::io::Error) -> NetError {
    NetError::Io { path: path.to_path_buf(), source }
}

fn to_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Reads the metadata of a checkpoint file: its configuration.
pub fn read_config(path: &Path) -> Result<NetConfig, NetError> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    config_of(path, &bytes)
}

/// Metadata keys the checkpoint format itself writes; extra metadata may not use them.
const RESERVED: [&str; 5] = ["format", "preset", "config", "adam_step", "optimizer"];

/// Reads every metadata entry of a checkpoint file (the format's own `format`, `preset`,
/// `config`, `adam_step`, `optimizer`, and any extra entries given to
/// [`Regressor::checkpoint_bytes`]), after checking that it is a checkpoint of this format.
/// Only the header is parsed; the tensors are not checked.
pub fn read_metadata(path: &Path) -> Result<BTreeMap<String, String>, NetError> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    Ok(metadata_of(path, &bytes)?.into_iter().collect())
}

/// The metadata of a checkpoint of this format (the `format` entry checked).
fn metadata_of(path: &Path, bytes: &[u8]) -> Result<HashMap<String, String>, NetError> {
    let (_, meta) = SafeTensors::read_metadata(bytes)
        .map_err(|e| ck_err(path, format!("not a safetensors file: {e}")))?;
    let info = meta
        .metadata()
        .clone()
        .ok_or_else(|| ck_err(path, "no metadata (expected `format` and `config`)"))?;
    match info.get("format") {
        Some(f) if f == FORMAT => Ok(info),
        other => {
            Err(ck_err(path, format!("metadata `format` is {other:?}, expected \"{FORMAT}\"")))
        }
    }
}

fn config_of(path: &Path, bytes: &[u8]) -> Result<NetConfig, NetError> {
    let info = metadata_of(path, bytes)?;
    let cfg = info.get("config").ok_or_else(|| ck_err(path, "metadata has no `config`"))?;
    serde_json::from_str(cfg).map_err(|e| ck_err(path, format!("metadata `config`: {e}")))
}

/// Tensor names of a parameter's Adam moments in a resumable checkpoint.
fn moment_names(param: &str) -> (String, String) {
    (format!("{param}.adam_m"), format!("{param}.adam_v"))
}

/// `bytes` (a serialised safetensors file) with its `__metadata__` object, written as
/// `unsorted`, replaced by the same entries sorted by key (the same length, so no offset
/// moves). Unchanged when the text is not found in the header.
fn sort_metadata(mut bytes: Vec<u8>, unsorted: &str) -> Vec<u8> {
    let Ok(map) = serde_json::from_str::<std::collections::BTreeMap<String, String>>(unsorted)
    else {
        return bytes;
    };
    let Ok(sorted) = serde_json::to_string(&map) else { return bytes };
    let header_len = bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .map_or(0, |b: [u8; 8]| u64::from_le_bytes(b) as usize);
    let header_end = (8 + header_len).min(bytes.len());
    let needle = unsorted.as_bytes();
    if sorted.len() != needle.len() || needle.is_empty() {
        return bytes;
    }
    if let Some(at) = bytes[8..header_end].windows(needle.len()).position(|w| w == needle) {
        bytes[8 + at..8 + at + needle.len()].copy_from_slice(sorted.as_bytes());
    }
    bytes
}

impl Regressor {
    /// Writes a checkpoint atomically (temporary file + rename): weights, BatchNorm running
    /// statistics and the configuration. Loading it starts a fresh optimiser.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), NetError> {
        self.write(path.as_ref(), false)
    }

    /// [`Regressor::save`] plus the optimiser's state (both Adam moments of every parameter and
    /// the step count), so that [`Regressor::resume`] continues training exactly where it
    /// stopped. Three times the size of a plain checkpoint. A network stepped with SGD since its
    /// last reset is refused (the format records Adam's state, not SGD's velocity).
    pub fn save_resumable(&self, path: impl AsRef<Path>) -> Result<(), NetError> {
        self.write(path.as_ref(), true)
    }

    /// The bytes of a checkpoint (what [`Regressor::save`] or, with `resumable`,
    /// [`Regressor::save_resumable`] writes), with `extra` metadata entries added: callers that
    /// keep their own record with the weights (a training loop's progress) write these bytes
    /// themselves and read the entries back with [`read_metadata`]. An extra key that the format
    /// itself uses (`format`, `preset`, `config`, `adam_step`, `optimizer`) is an error.
    ///
    /// ```
    /// use mocap_net::{read_metadata, NetConfig, Preset, Regressor};
    ///
    /// let net = Regressor::new(NetConfig::new(Preset::Tiny))?;
    /// let bytes = net.checkpoint_bytes(true, &[("epoch", "3")])?;
    /// let path = std::env::temp_dir().join(format!("mocap-net-meta-{}.st", std::process::id()));
    /// std::fs::write(&path, bytes).map_err(|e| mocap_net::NetError::Io { path: path.clone(), source: e })?;
    /// assert_eq!(read_metadata(&path)?["epoch"], "3");
    /// assert!(net.checkpoint_bytes(false, &[("format", "x")]).is_err());
    /// # std::fs::remove_file(&path).ok();
    /// # Ok::<(), mocap_net::NetError>(())
    /// ```
    pub fn checkpoint_bytes(
        &self,
        resumable: bool,
        extra: &[(&str, &str)],
    ) -> Result<Vec<u8>, NetError> {
        let path = Path::new("<checkpoint in memory>");
        if resumable && self.state == Some(crate::model::StateOf::Sgd) {
            return Err(ck_err(
                path,
                format!(
                    "a resumable checkpoint records Adam's state, but the {} steps since the last \
                     reset were SGD steps (their velocity is not recorded): save without the \
                     optimiser state, or reset_optimizer first",
                    self.adam_step()
                ),
            ));
        }
        let mut named: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (name, p) in self.params() {
            if resumable {
                let ((mn, vn), (m, v)) = (moment_names(&name), p.moments());
                named.push((mn, p.dims(), to_bytes(m)));
                named.push((vn, p.dims(), to_bytes(v)));
            }
            named.push((name, p.dims(), to_bytes(p.values())));
        }
        for (name, b) in self.buffers() {
            named.push((name, vec![b.len()], to_bytes(b)));
        }
        let views = named
            .iter()
            .map(|(n, dims, data)| {
                TensorView::new(Dtype::F32, dims.clone(), data)
                    .map(|v| (n.clone(), v))
                    .map_err(|e| ck_err(path, format!("tensor `{n}`: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let cfg = serde_json::to_string(self.config())
            .map_err(|e| ck_err(path, format!("config to JSON: {e}")))?;
        let mut meta = HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("preset".to_string(), self.config().preset.name().to_string()),
            ("config".to_string(), cfg),
            ("adam_step".to_string(), self.adam_step().to_string()),
            ("optimizer".to_string(), resumable.to_string()),
        ]);
        for (k, v) in extra {
            if RESERVED.contains(k) {
                return Err(ck_err(
                    path,
                    format!("extra metadata key `{k}` is one the checkpoint format uses"),
                ));
            }
            meta.insert((*k).to_string(), (*v).to_string());
        }
        // safetensors writes the metadata in its HashMap's (random) order; the same order's
        // text is rewritten sorted below, so identical networks give identical files.
        let unsorted = serde_json::to_string(&meta)
            .map_err(|e| ck_err(path, format!("metadata to JSON: {e}")))?;
        let bytes = safetensors::serialize(views, Some(meta))
            .map_err(|e| ck_err(path, format!("serialize: {e}")))?;
        Ok(sort_metadata(bytes, &unsorted))
    }

    fn write(&self, path: &Path, optimizer: bool) -> Result<(), NetError> {
        let bytes = self.checkpoint_bytes(optimizer, &[]).map_err(|e| match e {
            NetError::Checkpoint { message, .. } => ck_err(path, message),
            other => other,
        })?;
        let file_name = path.file_name().ok_or_else(|| ck_err(path, "path has no file name"))?;
        let mut tmp_name = std::ffi::OsString::from(".");
        tmp_name.push(file_name);
        tmp_name.push(format!(".tmp{}", std::process::id()));
        let tmp: PathBuf = path.with_file_name(tmp_name);
        let write = || -> std::io::Result<()> {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&bytes)?;
            f.sync_all()?;
            std::fs::rename(&tmp, path)
        };
        write().map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            io_err(path, e)
        })
    }

    /// Builds a network from a checkpoint (its configuration comes from the metadata), with a
    /// fresh optimiser (the moments of a resumable checkpoint are not read).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, NetError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
        let cfg = config_of(path, &bytes)?;
        let mut net = Regressor::new(cfg).map_err(|e| ck_err(path, format!("config: {e}")))?;
        net.fill_from(path, &bytes, false)?;
        Ok(net)
    }

    /// The element-wise mean of several checkpoints of one configuration: every weight and
    /// every BatchNorm running statistic averaged over the files (Polyak averaging of the
    /// checkpoints a training run kept), with a fresh optimiser. The configuration is the first
    /// file's; a later file of another configuration is an error naming it, as is an empty list.
    /// The sums are taken in f64, whose rounding is far below f32's.
    ///
    /// ```
    /// use mocap_net::{NetConfig, Preset, Regressor};
    ///
    /// let dir = std::env::temp_dir();
    /// let (a, b) = (dir.join(format!("avg-a-{}.st", std::process::id())), dir.join(format!("avg-b-{}.st", std::process::id())));
    /// Regressor::new(NetConfig::new(Preset::Tiny))?.save(&a)?;
    /// Regressor::new(NetConfig { seed: 2, ..NetConfig::new(Preset::Tiny) })?.save(&b)?;
    /// let mean = Regressor::average(&[&a, &b])?;
    /// assert_eq!(mean.config().preset, Preset::Tiny);
    /// # std::fs::remove_file(&a).ok(); std::fs::remove_file(&b).ok();
    /// # Ok::<(), mocap_net::NetError>(())
    /// ```
    pub fn average<P: AsRef<Path>>(paths: &[P]) -> Result<Self, NetError> {
        let Some(first) = paths.first() else {
            return Err(NetError::Config {
                field: "checkpoints",
                message: "averaging needs at least one checkpoint file".into(),
            });
        };
        let mut net = Regressor::load(first)?;
        let mut params: Vec<Vec<f64>> = net
            .params()
            .iter()
            .map(|(_, p)| p.values().iter().map(|&x| x as f64).collect())
            .collect();
        let mut bufs: Vec<Vec<f64>> =
            net.buffers().iter().map(|(_, b)| b.iter().map(|&x| x as f64).collect()).collect();
        // One network of the first file's configuration reads every later file in turn
        // (`load_weights` refuses a file of another configuration, naming it).
        let mut other = Regressor::new(*net.config())?;
        for path in &paths[1..] {
            other.load_weights(path)?;
            for (sum, (_, p)) in params.iter_mut().zip(other.params()) {
                sum.iter_mut().zip(p.values()).for_each(|(s, &x)| *s += x as f64);
            }
            for (sum, (_, b)) in bufs.iter_mut().zip(other.buffers()) {
                sum.iter_mut().zip(b).for_each(|(s, &x)| *s += x as f64);
            }
        }
        let n = paths.len() as f64;
        let mean = |sum: &[f64]| -> Vec<f32> { sum.iter().map(|&s| (s / n) as f32).collect() };
        for ((_, p), sum) in net.params_mut().into_iter().zip(&params) {
            p.set(&mean(sum));
        }
        for ((_, b), sum) in net.buffers_mut().into_iter().zip(&bufs) {
            *b = mean(sum);
        }
        net.reset_optimizer();
        Ok(net)
    }

    /// Loads a checkpoint's weights into this network and resets the optimiser. Its
    /// configuration (preset, input, output scaling) must equal this network's; otherwise a
    /// clear error, nothing changed.
    pub fn load_weights(&mut self, path: impl AsRef<Path>) -> Result<(), NetError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
        self.check_config(path, &bytes)?;
        self.fill_from(path, &bytes, false)
    }

    /// Loads a checkpoint written by [`Regressor::save_resumable`]: weights, running
    /// statistics, Adam moments and step count, so the next step is the one the saved run
    /// would have taken. The same configuration checks as [`Regressor::load_weights`]; a
    /// checkpoint without optimiser state is an error, nothing changed.
    ///
    /// ```
    /// use mocap_net::{NetConfig, Preset, Regressor};
    ///
    /// let net = Regressor::new(NetConfig::new(Preset::Tiny))?;
    /// let path = std::env::temp_dir().join(format!("mocap-net-doc-{}.st", std::process::id()));
    /// net.save_resumable(&path)?; // after some training steps, in practice
    /// let mut again = Regressor::new(NetConfig::new(Preset::Tiny))?;
    /// again.resume(&path)?;
    /// assert_eq!(again.adam_step(), net.adam_step());
    /// # std::fs::remove_file(&path).ok();
    /// # Ok::<(), mocap_net::NetError>(())
    /// ```
    pub fn resume(&mut self, path: impl AsRef<Path>) -> Result<(), NetError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
        self.check_config(path, &bytes)?;
        self.fill_from(path, &bytes, true)
    }

    /// The checkpoint's configuration must equal this network's.
    fn check_config(&self, path: &Path, bytes: &[u8]) -> Result<(), NetError> {
        let cfg = config_of(path, bytes)?;
        if cfg.preset != self.config().preset {
            return Err(ck_err(
                path,
                format!(
                    "holds preset `{}`, this network is preset `{}`",
                    cfg.preset,
                    self.config().preset
                ),
            ));
        }
        if cfg.input != self.config().input || cfg.output != self.config().output {
            return Err(ck_err(
                path,
                format!(
                    "input/output settings differ: file {:?} / {:?}, network {:?} / {:?}",
                    cfg.input,
                    cfg.output,
                    self.config().input,
                    self.config().output
                ),
            ));
        }
        Ok(())
    }

    /// Reads every tensor (and with `optimizer` the Adam state) and checks it before changing
    /// anything.
    fn fill_from(&mut self, path: &Path, bytes: &[u8], optimizer: bool) -> Result<(), NetError> {
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| ck_err(path, format!("not a safetensors file: {e}")))?;
        let step = if optimizer {
            let info = metadata_of(path, bytes)?;
            if info.get("optimizer").map(String::as_str) != Some("true") {
                return Err(NetError::NoOptimizerState { path: path.to_path_buf() });
            }
            let step = info.get("adam_step").ok_or_else(|| ck_err(path, "no `adam_step`"))?;
            let step: u64 =
                step.parse().map_err(|e| ck_err(path, format!("metadata `adam_step`: {e}")))?;
            Some(step)
        } else {
            None
        };
        let read = |name: &str, dims: &[usize]| -> Result<Vec<f32>, NetError> {
            let t =
                st.tensor(name).map_err(|_| ck_err(path, format!("missing tensor `{name}`")))?;
            if t.dtype() != Dtype::F32 || t.shape() != dims {
                return Err(ck_err(
                    path,
                    format!(
                        "tensor `{name}` is {:?} {:?}, expected F32 {dims:?}",
                        t.dtype(),
                        t.shape()
                    ),
                ));
            }
            let v: Vec<f32> = t
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(ck_err(path, format!("tensor `{name}` has a non-finite value at {i}")));
            }
            Ok(v)
        };
        // Read and check everything first, then write: a bad file changes nothing.
        let mut values = Vec::new();
        let mut moments = Vec::new();
        for (name, p) in self.params() {
            values.push(read(&name, &p.dims())?);
            if optimizer {
                let (mn, vn) = moment_names(&name);
                moments.push((read(&mn, &p.dims())?, read(&vn, &p.dims())?));
            }
        }
        let mut bufs = Vec::new();
        for (name, b) in self.buffers() {
            bufs.push(read(&name, &[b.len()])?);
        }
        for ((_, p), v) in self.params_mut().into_iter().zip(&values) {
            p.set(v);
        }
        self.reset_optimizer();
        if let Some(step) = step {
            for ((_, p), (m, v)) in self.params_mut().into_iter().zip(&moments) {
                p.set_moments(m, v);
            }
            self.adam_step = step;
            self.state = (step > 0).then_some(crate::model::StateOf::Adam);
        }
        for ((_, b), v) in self.buffers_mut().into_iter().zip(bufs) {
            *b = v;
        }
        Ok(())
    }
}
