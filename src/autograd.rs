//! Reverse-mode automatic differentiation.
//!
//! An op whose inputs require gradients records a [`Node`] on its output: the backward
//! rule and the input tensors. `backward()` orders the nodes reachable from a scalar loss
//! (reverse topological order, iteratively, so deep graphs do not overflow the stack), then
//! runs each rule once with the summed gradient of its output. A tensor read twice (the
//! siamese branches, the two heads) receives both contributions, added in place where the
//! gradient buffer is not shared. Intermediate gradients are dropped as soon as their node
//! has run; only leaf gradients are returned, in [`Grads`].

use std::cell::Cell;
use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::tensor::Tensor;

thread_local! {
    /// Whether ops on this thread record autograd nodes (as PyTorch, the mode is per thread).
    static GRAD_ENABLED: Cell<bool> = const { Cell::new(true) };
}

thread_local! {
    /// When set, backward synchronises after every node and adds its time here, by op name
    /// (a profiling aid: it serialises the GPU work).
    static PROFILE: std::cell::RefCell<Option<HashMap<&'static str, (f64, usize)>>> = const { std::cell::RefCell::new(None) };
}

/// Starts (or stops, returning the totals) per-op timing of backward passes on this thread:
/// (op name, seconds, nodes), slowest first.
pub fn profile_backward(on: bool) -> Vec<(&'static str, f64, usize)> {
    PROFILE.with(|p| {
        let old = p.replace(if on { Some(HashMap::new()) } else { None });
        let mut v: Vec<_> = old.unwrap_or_default().into_iter().map(|(k, (t, n))| (k, t, n)).collect();
        v.sort_by(|a, b| b.1.total_cmp(&a.1));
        v
    })
}

/// Whether ops on this thread record autograd nodes.
pub fn grad_enabled() -> bool {
    GRAD_ENABLED.with(|g| g.get())
}

/// Inference mode: until the guard drops, ops on this thread record no autograd nodes.
pub fn no_grad() -> NoGradGuard {
    NoGradGuard { previous: GRAD_ENABLED.with(|g| g.replace(false)) }
}

/// Restores the previous autograd mode on drop.
pub struct NoGradGuard {
    previous: bool,
}

impl Drop for NoGradGuard {
    fn drop(&mut self) {
        GRAD_ENABLED.with(|g| g.set(self.previous));
    }
}

/// A backward rule. It sits next to its forward op in `ops/`.
pub trait Backward: Send + Sync {
    /// Name for error messages.
    fn name(&self) -> &'static str;
    /// Adds the gradients of `inputs` (the node's inputs, in forward order) to `grads`,
    /// given the gradient of the output. Inputs that do not require gradients are skipped.
    fn backward(&self, inputs: &[Tensor], grad_output: &Tensor, grads: &mut GradSink) -> Result<()>;
}

/// A recorded op: its rule and its inputs.
pub struct Node {
    pub(crate) op: Box<dyn Backward>,
    pub(crate) inputs: Vec<Tensor>,
}

/// Attaches a node to `output` if gradients are enabled and any input requires them.
/// `make` runs only then, so ops build their saved state only when needed.
pub(crate) fn record(output: Tensor, inputs: &[&Tensor], make: impl FnOnce() -> Box<dyn Backward>) -> Tensor {
    if !grad_enabled() || !inputs.iter().any(|t| t.requires_grad()) {
        return output;
    }
    let node = Arc::new(Node { op: make(), inputs: inputs.iter().map(|t| (*t).clone()).collect() });
    output.with_node(node)
}

/// Gradients of leaf tensors (parameters), by tensor identity.
#[derive(Default, Debug)]
pub struct Grads {
    map: HashMap<u64, Tensor>,
}

impl Grads {
    pub fn new() -> Grads {
        Grads::default()
    }
    /// The gradient of `t`, if `t` received one.
    pub fn get(&self, t: &Tensor) -> Option<&Tensor> {
        self.map.get(&t.id())
    }
    pub fn remove(&mut self, t: &Tensor) -> Option<Tensor> {
        self.map.remove(&t.id())
    }
    pub fn len(&self) -> usize {
        self.map.len()
    }
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }
    pub fn clear(&mut self) {
        self.map.clear();
    }
    /// Adds `g` to the gradient stored for id (in place when possible).
    fn add(&mut self, id: u64, g: Tensor) -> Result<()> {
        match self.map.remove(&id) {
            None => {
                self.map.insert(id, g);
            }
            Some(existing) => {
                let sum = if existing.is_exclusive() {
                    crate::tensor::add_assign(&existing, &g)?;
                    existing
                } else if g.is_exclusive() {
                    crate::tensor::add_assign(&g, &existing)?;
                    g
                } else {
                    crate::tensor::add_new(&existing, &g)?
                };
                self.map.insert(id, sum);
            }
        }
        Ok(())
    }
}

/// What a backward rule writes its input gradients into (the gradients of the pass so far).
pub struct GradSink {
    grads: Grads,
}

impl GradSink {
    /// Whether `input` wants a gradient.
    pub fn wants(&self, input: &Tensor) -> bool {
        input.requires_grad()
    }

    /// Adds `g` to the gradient of `input`.
    pub fn accumulate(&mut self, input: &Tensor, g: Tensor) -> Result<()> {
        if !input.requires_grad() {
            return Ok(());
        }
        if g.dims() != input.dims() {
            return Err(Error::Autograd(format!(
                "gradient of shape {} for a tensor of shape {}",
                g.shape(),
                input.shape()
            )));
        }
        self.grads.add(input.id(), g)
    }

    /// Lets a kernel with an `accumulate` flag add straight into the existing gradient of
    /// `input`. `write(Some(existing))` must add into `existing` in place and return `None`;
    /// `write(None)` returns a fresh gradient.
    pub fn accumulate_with(
        &mut self,
        input: &Tensor,
        write: impl FnOnce(Option<&Tensor>) -> Result<Option<Tensor>>,
    ) -> Result<()> {
        if !input.requires_grad() {
            return Ok(());
        }
        let existing = self.grads.map.remove(&input.id());
        match existing {
            Some(e) if e.is_exclusive() => {
                write(Some(&e))?;
                self.grads.map.insert(input.id(), e);
                Ok(())
            }
            other => {
                if let Some(e) = other {
                    self.grads.map.insert(input.id(), e);
                }
                let fresh = write(None)?.ok_or_else(|| Error::Autograd("backward rule returned no gradient".into()))?;
                self.accumulate(input, fresh)
            }
        }
    }
}

/// Reshape: the gradient is the output gradient under the input's shape.
pub(crate) struct ReshapeBackward;

impl Backward for ReshapeBackward {
    fn name(&self) -> &'static str {
        "reshape"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let x = &inputs[0];
        grads.accumulate(x, g.reshape(x.shape().clone())?)
    }
}

/// Nodes reachable from `root`, each after every node that reads its output.
fn reverse_topological(root: &Tensor) -> Vec<Tensor> {
    // Iterative post-order DFS; reversed, it lists consumers before producers.
    let mut order = Vec::new();
    let mut visited = HashSet::new();
    let mut stack: Vec<(Tensor, bool)> = vec![(root.clone(), false)];
    while let Some((t, expanded)) = stack.pop() {
        if expanded {
            order.push(t);
            continue;
        }
        if !visited.insert(t.id()) {
            continue;
        }
        stack.push((t.clone(), true));
        if let Some(node) = t.node() {
            for input in &node.inputs {
                if input.requires_grad() && !visited.contains(&input.id()) {
                    stack.push((input.clone(), false));
                }
            }
        }
    }
    order.reverse();
    order
}

impl Tensor {
    /// Backpropagates from this scalar and returns the gradients of all leaves that
    /// require them.
    pub fn backward(&self) -> Result<Grads> {
        let mut grads = Grads::new();
        self.backward_into(&mut grads)?;
        Ok(grads)
    }

    /// Backpropagates and adds the leaf gradients into `grads` (gradient accumulation over
    /// micro-batches).
    pub fn backward_into(&self, grads: &mut Grads) -> Result<()> {
        if self.numel() != 1 {
            return Err(Error::Autograd(format!("backward() needs a scalar loss, got shape {}", self.shape())));
        }
        if !self.requires_grad() {
            return Err(Error::Autograd("backward() on a tensor that does not require gradients".into()));
        }
        let _no_grad = no_grad();
        let order = reverse_topological(self);
        let mut sink = GradSink { grads: Grads::new() };
        sink.grads.map.insert(self.id(), Tensor::full(self.gpu(), self.shape().clone(), 1.0)?);
        for t in order {
            let Some(g) = sink.grads.map.remove(&t.id()) else {
                continue;
            };
            match t.node() {
                Some(node) => {
                    let profiling = PROFILE.with(|p| p.borrow().is_some());
                    let started = profiling.then(|| {
                        let _ = self.gpu().synchronize();
                        std::time::Instant::now()
                    });
                    let result = node.op.backward(&node.inputs, &g, &mut sink);
                    if let Some(t0) = started {
                        let _ = self.gpu().synchronize();
                        let dt = t0.elapsed().as_secs_f64();
                        PROFILE.with(|p| {
                            if let Some(m) = p.borrow_mut().as_mut() {
                                let e = m.entry(node.op.name()).or_insert((0.0, 0));
                                e.0 += dt;
                                e.1 += 1;
                            }
                        });
                    }
                    result.map_err(|e| match e {
                        Error::Shape { op, detail } => {
                            Error::Shape { op, detail: format!("{detail} (in the backward of {})", node.op.name()) }
                        }
                        other => other,
                    })?;
                }
                None => grads.add(t.id(), g)?,
            }
        }
        Ok(())
    }
}
