use crate::error::{HdmpcError, Result};

/// Many messages as flat buffers: message k goes from participant `senders[k]` to
/// `receivers[k]` and carries `data[offsets[k]..offsets[k + 1]]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Bulk {
    pub senders: Vec<usize>,
    pub receivers: Vec<usize>,
    pub offsets: Vec<usize>,
    pub data: Vec<f64>,
}

impl Default for Bulk {
    fn default() -> Self {
        Self {
            senders: Vec::new(),
            receivers: Vec::new(),
            offsets: vec![0],
            data: Vec::new(),
        }
    }
}

impl Bulk {
    /// Checks the layout (what the Channel handed back must describe its own data).
    pub fn from_parts(
        senders: Vec<usize>,
        receivers: Vec<usize>,
        offsets: Vec<usize>,
        data: Vec<f64>,
    ) -> Result<Self> {
        let n = senders.len();
        let rising = offsets.windows(2).all(|w| w[0] <= w[1]);
        if receivers.len() != n
            || offsets.len() != n + 1
            || offsets[0] != 0
            || offsets[n] != data.len()
            || !rising
        {
            return Err(HdmpcError::invalid(
                "bulk",
                "senders and receivers of one length n, offsets of n + 1 rising from 0 to len(data)",
            ));
        }
        Ok(Self {
            senders,
            receivers,
            offsets,
            data,
        })
    }

    pub fn len(&self) -> usize {
        self.senders.len()
    }

    pub fn is_empty(&self) -> bool {
        self.senders.is_empty()
    }

    /// Appends one message; `payload` is its data in order.
    pub fn push(&mut self, sender: usize, receiver: usize, payload: impl IntoIterator<Item = f64>) {
        self.senders.push(sender);
        self.receivers.push(receiver);
        self.data.extend(payload);
        self.offsets.push(self.data.len());
    }

    /// The messages of `parts`, in order.
    pub fn concat(parts: Vec<Bulk>) -> Self {
        let mut out = Self::default();
        for part in parts {
            let at = out.data.len();
            out.senders.extend(part.senders);
            out.receivers.extend(part.receivers);
            out.offsets.extend(part.offsets[1..].iter().map(|o| o + at));
            out.data.extend(part.data);
        }
        out
    }

    /// (sender, receiver, data) of message k.
    pub fn message(&self, k: usize) -> (usize, usize, &[f64]) {
        (
            self.senders[k],
            self.receivers[k],
            &self.data[self.offsets[k]..self.offsets[k + 1]],
        )
    }
}
