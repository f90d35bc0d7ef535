//! `describe`: the module tree and parameter counts of a config, as text or JSON.
//!
//! Why: the parameter count is the cheapest end-to-end check that a config builds the paper's
//! network (201,087,649 / 108,837,665 / 165,638,177 for Meta-World / iTHOR / Bridge), and the tree
//! shows where the weights sit. Building the model for this initialises no tensor (burn's lazy
//! parameters report their shapes), so describing the 200M-parameter preset is instant.

use std::collections::HashMap;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor};
use serde::Serialize;

use super::config::{ConfigError, UnetConfig};
use super::load::{ParamInfo, param_infos};
use super::wrapper::AvdcUnet;

/// One sub-module of the tree.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ModuleNode {
    /// Dotted state-dict prefix, e.g. `input_blocks.1.0`.
    pub path: String,
    /// Depth in the tree (top-level modules are 1).
    pub depth: usize,
    /// Module type (`ResBlock`, `AttentionBlock`, `Sequential` for tuples, `List` for vectors…).
    pub kind: String,
    /// Parameters in this sub-tree.
    pub params: usize,
}

/// The description of one model config.
#[derive(Debug, Clone, Serialize)]
pub struct ModelDescription {
    /// The config described.
    pub config: UnetConfig,
    /// Total number of parameters (scalars).
    pub total_params: usize,
    /// Number of parameter tensors.
    pub num_tensors: usize,
    /// Sub-modules in visit order (those holding parameters).
    pub modules: Vec<ModuleNode>,
    /// Every parameter tensor with its state-dict key and shape.
    pub tensors: Vec<ParamInfo>,
}

/// Records the type of every module path (from the container type its children report).
struct KindCollector {
    path: Vec<Option<String>>,
    kinds: HashMap<String, String>,
}

impl KindCollector {
    fn current(&self) -> String {
        let parts: Vec<&str> = self.path.iter().flatten().map(String::as_str).collect();
        parts.join(".")
    }
}

impl ModuleVisitor for KindCollector {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        let kind = match container_type {
            "Tuple" => Some("Sequential".to_string()),
            "Vec" => Some("List".to_string()),
            t => t.strip_prefix("Struct:").map(str::to_string),
        };
        if let Some(kind) = kind {
            self.kinds.entry(self.current()).or_insert(kind);
        }
        let skip = container_type.starts_with("Enum:");
        self.path.push((!skip).then(|| name.to_string()));
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, _: &Param<Tensor<D>>) {}
}

/// Describes an existing model (its config is recorded as given).
pub fn describe_model(model: &AvdcUnet, config: &UnetConfig) -> ModelDescription {
    let tensors = param_infos(&model.unet);
    let mut kinds = KindCollector {
        path: Vec::new(),
        kinds: HashMap::new(),
    };
    model.unet.visit(&mut kinds);

    let mut order: Vec<String> = Vec::new();
    let mut counts: HashMap<String, usize> = HashMap::new();
    for t in &tensors {
        let n: usize = t.shape.iter().product();
        let segments: Vec<&str> = t.name.split('.').collect();
        for end in 1..segments.len() {
            let prefix = segments[..end].join(".");
            let entry = counts.entry(prefix.clone()).or_insert_with(|| {
                order.push(prefix.clone());
                0
            });
            *entry += n;
        }
    }
    let modules = order
        .into_iter()
        .map(|path| ModuleNode {
            depth: path.split('.').count(),
            kind: kinds.kinds.get(&path).cloned().unwrap_or_default(),
            params: counts.get(&path).copied().unwrap_or(0),
            path,
        })
        .collect();
    ModelDescription {
        config: config.clone(),
        total_params: tensors
            .iter()
            .map(|t| t.shape.iter().product::<usize>())
            .sum(),
        num_tensors: tensors.len(),
        modules,
        tensors,
    }
}

/// Builds `config`'s model without initialising any tensor and describes it.
pub fn describe(config: &UnetConfig, device: &Device) -> Result<ModelDescription, ConfigError> {
    let model = AvdcUnet::new(config, device, 0)?;
    Ok(describe_model(&model, config))
}

/// `1234567` → `1,234,567`.
pub fn thousands(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::with_capacity(s.len() + s.len() / 3);
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

impl ModelDescription {
    /// The tree down to `max_depth` levels (e.g. 2 shows `input_blocks.1`; 3 shows
    /// `input_blocks.1.0`), one module per line with its type and parameter count.
    pub fn to_text(&self, max_depth: usize) -> String {
        let c = &self.config;
        let mut out = format!(
            "AvdcUnet: {}×{} frames, T = {} ({} predicted), conditioning {:?}, C0 {}, mult {:?}, \
             {} res blocks, attention at {:?}, {} ch/head, tokens of width {}\n",
            c.image_size[0],
            c.image_size[1],
            c.sample_per_seq,
            c.future_frames(),
            c.conditioning,
            c.model_channels,
            c.channel_mult,
            c.num_res_blocks,
            c.attention_resolutions,
            c.num_head_channels,
            c.task_token_channels,
        );
        for m in self.modules.iter().filter(|m| m.depth <= max_depth) {
            let indent = "  ".repeat(m.depth - 1);
            let label = format!("{indent}{}", m.path);
            out.push_str(&format!(
                "{label:<48} {:<18} {:>13}\n",
                m.kind,
                thousands(m.params)
            ));
        }
        out.push_str(&format!(
            "total: {} parameters in {} tensors\n",
            thousands(self.total_params),
            self.num_tensors
        ));
        out
    }
}
