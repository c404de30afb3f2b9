//! A sweep's methods by name: `bpr+drqbc` is an encoder ([`Encoding`]) and an agent
//! ([`Backbone`]: a pixel agent, or on state `td3bc`, `cql`, `edac`); a shared pretraining run
//! is named by its [`Pretraining`] tag (`bpr`, `bpr-release`, `curl`, …). Every name parses
//! back into the value that wrote it.

use crate::agent::Algo;
use crate::data::ObsKind;
use crate::model::Layout;
use crate::objective::Objective;
use crate::train::state::StateAlgo;
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

/// A pretraining run's objective and layout, named by its tag: the objective's name, or
/// `bpr-release` for BPR in the release code's layout (the baselines run in the paper's); on
/// state, `-for-cql` / `-for-edac` after it for the encoder the authors pair with those
/// backbones (`vbpr pretrain --for`; TD3+BC's is the plain tag).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Pretraining {
    pub objective: Objective,
    pub layout: Layout,
    pub paired: Option<StateAlgo>,
}

impl Pretraining {
    pub fn tag(self) -> String {
        let base = match (self.objective, self.layout) {
            (Objective::Bpr, Layout::Release) => "bpr-release".into(),
            (o, _) => o.name().to_string(),
        };
        match self.paired {
            Some(algo) => format!("{base}-for-{}", algo.name()),
            None => base,
        }
    }

    /// The pretraining a tag names (`None`: unknown).
    pub fn parse(tag: &str) -> Option<Self> {
        if let Some((base, algo)) = tag.rsplit_once("-for-") {
            let algo = StateAlgo::ALL
                .into_iter()
                .find(|a| a.name() == algo && *a != StateAlgo::Td3bc)?;
            return Self::parse(base)
                .filter(|p| p.paired.is_none())
                .map(|p| Self {
                    paired: Some(algo),
                    ..p
                });
        }
        if tag == "bpr-release" {
            return Some(Self {
                objective: Objective::Bpr,
                layout: Layout::Release,
                paired: None,
            });
        }
        <Objective as clap::ValueEnum>::from_str(tag, false)
            .ok()
            .map(|objective| Self {
                objective,
                layout: Layout::Paper,
                paired: None,
            })
    }
}

impl TryFrom<String> for Pretraining {
    type Error = anyhow::Error;
    fn try_from(s: String) -> Result<Self> {
        Self::parse(&s).ok_or_else(|| anyhow::anyhow!("unknown pretraining '{s}'"))
    }
}

impl From<Pretraining> for String {
    fn from(p: Pretraining) -> String {
        p.tag()
    }
}

/// Where a method's encoder comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Encoding {
    /// Trained from scratch by the agent (`drqbc`).
    Scratch,
    /// Pretrained by an objective, then frozen: `bpr+drqbc` (the paper's layout),
    /// `bpr-release+drqbc` (the release code's), `driml+`, `homer+`, `curl+`, `inverse+`,
    /// `sgi+drqbc` (the BPR paper's Figure 4 baselines, all in the paper's layout).
    Pretrained(Pretraining),
    /// A fresh encoder trained by the BPR loss alongside the agent (`bpr-cotrain+drqbc`).
    Cotrain,
    /// A fresh encoder, frozen and never trained (`random+drqbc`): the control for what any
    /// pretraining adds.
    Random,
}

impl Encoding {
    /// The method-name prefix (before `+`), or `None` from scratch.
    pub fn prefix(self) -> Option<String> {
        match self {
            Encoding::Scratch => None,
            Encoding::Pretrained(p) => Some(p.tag()),
            Encoding::Cotrain => Some("bpr-cotrain".into()),
            Encoding::Random => Some("random".into()),
        }
    }

    /// The encoding a method-name prefix names (`None`: unknown).
    pub fn parse(prefix: &str) -> Option<Self> {
        match prefix {
            "bpr-cotrain" => Some(Encoding::Cotrain),
            "random" => Some(Encoding::Random),
            _ => Pretraining::parse(prefix).map(Encoding::Pretrained),
        }
    }
}

/// A method's agent: a pixel agent on V-D4RL frames, or one of the BPR paper's D4RL backbones
/// on state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Backbone {
    Pixels(Algo),
    State(StateAlgo),
}

impl Backbone {
    pub const ALL: [Backbone; 6] = [
        Backbone::Pixels(Algo::Drqbc),
        Backbone::Pixels(Algo::Drqcql),
        Backbone::Pixels(Algo::Bc),
        Backbone::State(StateAlgo::Td3bc),
        Backbone::State(StateAlgo::Cql),
        Backbone::State(StateAlgo::Edac),
    ];

    pub fn name(self) -> &'static str {
        match self {
            Backbone::Pixels(a) => a.name(),
            Backbone::State(a) => a.name(),
        }
    }

    /// What its datasets hold.
    pub fn obs(self) -> ObsKind {
        match self {
            Backbone::Pixels(_) => ObsKind::Pixels,
            Backbone::State(_) => ObsKind::State,
        }
    }
}

/// A method of the grid: an encoder and an agent, named `prefix+agent` (the agent alone from
/// scratch).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Method {
    pub encoding: Encoding,
    pub algo: Backbone,
}

impl std::str::FromStr for Method {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        let prefixes = "bpr, bpr-release, bpr-cotrain, driml, homer, curl, inverse or sgi";
        let (encoding, algo) = match s.split_once('+') {
            Some((p, a)) => match Encoding::parse(p) {
                Some(e) => (e, a),
                None => {
                    bail!("sweep method '{s}': unknown encoder prefix '{p}' (expected {prefixes})")
                }
            },
            None => (Encoding::Scratch, s),
        };
        let Some(algo) = Backbone::ALL.into_iter().find(|b| b.name() == algo) else {
            bail!(
                "sweep method '{s}': expected drqbc, drqcql or bc (pixels) or td3bc, cql or edac \
                 (state), optionally after an encoder prefix ({prefixes}) and a +"
            )
        };
        if encoding == Encoding::Cotrain && algo == Backbone::Pixels(Algo::Bc) {
            bail!("sweep method '{s}': co-training needs an agent with a critic (drqbc or drqcql)");
        }
        if let Encoding::Pretrained(p) = encoding {
            if p.paired.is_some() {
                bail!(
                    "sweep method '{s}': the state encoder follows the backbone (bpr+cql \
                     pretrains the one CQL's authors use); leave '-for-…' out of the name"
                );
            }
        }
        if algo.obs() == ObsKind::State {
            match encoding {
                Encoding::Pretrained(p) if p.layout != Layout::Paper => bail!(
                    "sweep method '{s}': the release layout is the pixel encoder's; on state \
                     use bpr+{}",
                    algo.name()
                ),
                Encoding::Pretrained(p) if !Objective::ON_STATE.contains(&p.objective) => bail!(
                    "sweep method '{s}': {} needs pixels; on state: {}",
                    p.objective.name(),
                    Objective::ON_STATE.map(Objective::name).join(", ")
                ),
                _ => {}
            }
        }
        Ok(Method { encoding, algo })
    }
}

impl TryFrom<String> for Method {
    type Error = anyhow::Error;
    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

impl From<Method> for String {
    fn from(m: Method) -> String {
        m.name()
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name())
    }
}

impl Method {
    pub fn name(&self) -> String {
        match self.encoding.prefix() {
            Some(p) => format!("{p}+{}", self.algo.name()),
            None => self.algo.name().to_string(),
        }
    }

    /// The pretraining run this method's agent needs.
    /// The pretraining run the method's encoder comes from: on state, the encoder the authors
    /// pair with the backbone (CQL's and EDAC's their own, TD3+BC's the plain one).
    pub fn pretraining(&self) -> Option<Pretraining> {
        match self.encoding {
            Encoding::Pretrained(p) => Some(Pretraining {
                paired: match self.algo {
                    Backbone::State(a) if a != StateAlgo::Td3bc => Some(a),
                    _ => None,
                },
                ..p
            }),
            Encoding::Scratch | Encoding::Cotrain | Encoding::Random => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On state, `bpr+cql` and `bpr+edac` need the encoder their authors pair with them, named
    /// by its own tag (which parses back); `bpr+td3bc` and the pixel methods keep the plain one.
    #[test]
    fn state_methods_pretrain_the_encoder_their_backbone_is_paired_with() {
        let tag = |m: &str| m.parse::<Method>().unwrap().pretraining().unwrap().tag();
        assert_eq!(tag("bpr+td3bc"), "bpr");
        assert_eq!(tag("bpr+cql"), "bpr-for-cql");
        assert_eq!(tag("inverse+edac"), "inverse-for-edac");
        assert_eq!(tag("bpr+drqbc"), "bpr");
        for t in ["bpr-for-cql", "homer-for-edac", "bpr", "bpr-release"] {
            assert_eq!(Pretraining::parse(t).unwrap().tag(), t);
        }
        assert!(Pretraining::parse("bpr-for-td3bc").is_none());
        assert!(Pretraining::parse("bpr-for-ppo").is_none());
        let err = "bpr-for-cql+cql".parse::<Method>().unwrap_err().to_string();
        assert!(err.contains("follows the backbone"), "{err}");
    }
}
