//! An optional record of what a forward pass did, layer by layer: output
//! shape and multiply-adds. It is how the spec's size tables are tested and
//! how `drive models` counts compute, from the same code that runs the net
//! rather than from a second, hand-kept description that could drift.

#[derive(Clone, Debug, PartialEq)]
pub struct Layer {
    pub name: String,
    /// Output shape of one sample, without the leading batch (or batch*frames) dimension.
    pub shape: Vec<usize>,
    /// Multiply-adds of this call over the whole batch it saw.
    pub macs: u64,
}

#[derive(Debug, Default)]
pub struct Trace {
    enabled: bool,
    pub layers: Vec<Layer>,
}

impl Trace {
    /// A trace that records nothing: what a plain `forward` passes down.
    pub fn off() -> Self {
        Self::default()
    }

    pub fn on() -> Self {
        Self { enabled: true, layers: Vec::new() }
    }

    pub fn enabled(&self) -> bool {
        self.enabled
    }

    pub fn record(&mut self, name: &str, shape: &[usize], macs: u64) {
        if self.enabled {
            self.layers.push(Layer { name: name.to_string(), shape: shape.to_vec(), macs });
        }
    }

    pub fn total_macs(&self) -> u64 {
        self.layers.iter().map(|l| l.macs).sum()
    }

    /// The recorded output shape of the layer named `name`.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.layers.iter().find(|l| l.name == name).map(|l| l.shape.as_slice())
    }
}
