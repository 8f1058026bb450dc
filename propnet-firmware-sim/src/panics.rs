//! The panic-path check: which panics the firmware's control tick and model load can reach,
//! read from the call graph of the thumbv7em ELF's disassembly (`arm-none-eabi-objdump -d
//! -C`).
//!
//! Every direct branch from one function into another (`bl`, `b.w`, a conditional `bcs.w`
//! ...) is an edge. From the roots (the firmware's never-inlined `load_model`, `bind_mpc` or
//! `bind_planner`, and `control_tick`) the check walks the edges and reports each branch into a panic entry
//! (`core::panicking::*`, `core::slice::index::*`, `unwrap_failed`, `len_mismatch_fail`,
//! the panic handler), and each indirect call (`blx rN`) it cannot follow: an indirect call
//! in the reachable code could reach anything, so the check cannot pass with one.

use crate::qemu::LoopTask;
use crate::SimError;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;

/// The roots of the loop firmware's panic-path check for `task`: model load, the
/// controller's binding to its memory, and the control tick (`firmware/src/main.rs`).
pub fn roots(task: LoopTask) -> [&'static str; 3] {
    [
        "propnet_firmware::load_model",
        match task {
            LoopTask::Rope => "propnet_firmware::bind_mpc",
            LoopTask::Cradle => "propnet_firmware::bind_planner",
        },
        "propnet_firmware::control_tick",
    ]
}

/// One branch from a function to another.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Branch {
    /// Address of the branch instruction.
    pub addr: u64,
    /// The function branched to.
    pub target: String,
}

/// The direct call graph of a disassembly.
#[derive(Clone, Debug, Default)]
pub struct CallGraph {
    /// Each function's branches into other functions, in address order.
    pub branches: BTreeMap<String, Vec<Branch>>,
    /// Each function's indirect calls and jumps (`blx rN`, `bx rN` other than `bx lr`).
    pub indirect: BTreeMap<String, Vec<u64>>,
}

/// Whether `name` (demangled) is where a panic starts.
pub fn is_panic(name: &str) -> bool {
    name.starts_with("core::panicking::")
        || name.starts_with("core::slice::index::")
        || name.contains("rust_begin_unwind")
        || name.ends_with("unwrap_failed")
        || name.ends_with("expect_failed")
        || name.ends_with("len_mismatch_fail")
        || name.contains("panic_fmt")
        || name.contains("panic_bounds_check")
}

impl CallGraph {
    /// Parses `objdump -d -C` output: function headers `<addr> <name>:` and instruction lines
    /// `<addr>:\t<mnemonic>\t<operands>` whose branch operand names `<name[+0xoff]>`.
    pub fn parse(disassembly: &str) -> Self {
        let mut g = CallGraph::default();
        let mut current: Option<String> = None;
        for line in disassembly.lines() {
            if let Some((_, name)) = header(line) {
                g.branches.entry(name.clone()).or_default();
                current = Some(name);
                continue;
            }
            let (Some(f), Some((addr, mnemonic, operands))) = (&current, instruction(line)) else {
                continue;
            };
            let m = mnemonic.trim_end_matches(".w").trim_end_matches(".n");
            if m == "blx" || m == "bx" {
                let reg = operands.split_whitespace().next().unwrap_or("");
                if reg != "lr" && !operands.contains('<') {
                    g.indirect.entry(f.clone()).or_default().push(addr);
                    continue;
                }
            }
            if !is_branch(m) {
                continue;
            }
            if let Some(target) = branch_target(operands) {
                if target != *f {
                    g.branches.entry(f.clone()).or_default().push(Branch {
                        addr,
                        target: target.to_string(),
                    });
                }
            }
        }
        g
    }

    /// Every function reachable from `roots` along direct branches, not entering panic
    /// entries (they are reported, not followed).
    pub fn reachable(&self, roots: &[&str]) -> BTreeSet<String> {
        let mut seen: BTreeSet<String> = roots.iter().map(|r| r.to_string()).collect();
        let mut stack: Vec<String> = seen.iter().cloned().collect();
        while let Some(f) = stack.pop() {
            for b in self.branches.get(&f).into_iter().flatten() {
                if !is_panic(&b.target) && seen.insert(b.target.clone()) {
                    stack.push(b.target.clone());
                }
            }
        }
        seen
    }

    /// The check from `roots`.
    pub fn check(&self, roots: &[&str]) -> PanicReport {
        let missing: Vec<String> = roots
            .iter()
            .filter(|r| !self.branches.contains_key(**r))
            .map(|r| r.to_string())
            .collect();
        let reach = self.reachable(roots);
        let mut sites = Vec::new();
        let mut indirect = Vec::new();
        for f in &reach {
            for b in self.branches.get(f).into_iter().flatten() {
                if is_panic(&b.target) {
                    sites.push((f.clone(), b.clone()));
                }
            }
            for &a in self.indirect.get(f).into_iter().flatten() {
                indirect.push((f.clone(), a));
            }
        }
        PanicReport {
            roots: roots.iter().map(|r| r.to_string()).collect(),
            missing,
            reachable: reach.len(),
            sites,
            indirect,
        }
    }
}

/// `<hex> <name>:` → (address, name).
pub(crate) fn header(line: &str) -> Option<(u64, String)> {
    let (addr, rest) = line.split_once(' ')?;
    let addr = u64::from_str_radix(addr, 16).ok()?;
    let name = rest.strip_prefix('<')?.strip_suffix(">:")?;
    Some((addr, name.to_string()))
}

/// ` <hex>:\t<mnemonic>\t<operands>` → (address, mnemonic, operands).
pub(crate) fn instruction(line: &str) -> Option<(u64, &str, &str)> {
    let (addr, rest) = line.trim_start().split_once(':')?;
    let addr = u64::from_str_radix(addr, 16).ok()?;
    let mut fields = rest.trim_start().splitn(2, char::is_whitespace);
    let mnemonic = fields.next()?;
    Some((addr, mnemonic, fields.next().unwrap_or("").trim()))
}

/// `b`, `bl` and the conditional forms (`beq`, `bcs` ...); not `bic`, `bfi`, `bkpt` ...
pub(crate) fn is_branch(m: &str) -> bool {
    const CONDS: [&str; 16] = [
        "eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt",
        "le",
    ];
    match m.strip_prefix('b') {
        Some("") | Some("l") => true,
        Some(c) => CONDS.contains(&c),
        None => false,
    }
}

/// The function named by a branch operand `<hex> <name+0xoff>` (the name may hold `<>`).
fn branch_target(operands: &str) -> Option<&str> {
    let start = operands.find('<')?;
    let inner = operands[start + 1..].strip_suffix('>')?;
    Some(match inner.rfind("+0x") {
        Some(i) if inner[i + 3..].bytes().all(|b| b.is_ascii_hexdigit()) => &inner[..i],
        _ => inner,
    })
}

/// What the check found.
#[derive(Clone, Debug)]
pub struct PanicReport {
    /// The roots asked for.
    pub roots: Vec<String>,
    /// Roots not in the binary (inlined or renamed: the check cannot pass).
    pub missing: Vec<String>,
    /// Functions reachable from the roots (panic entries not counted).
    pub reachable: usize,
    /// Branches from reachable functions into panic entries: (function, branch).
    pub sites: Vec<(String, Branch)>,
    /// Indirect calls in reachable functions: (function, address).
    pub indirect: Vec<(String, u64)>,
}

impl PanicReport {
    /// No panic reachable, no indirect call, every root found.
    pub fn clean(&self) -> bool {
        self.missing.is_empty() && self.sites.is_empty() && self.indirect.is_empty()
    }
}

impl std::fmt::Display for PanicReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "panic-path check from {}: {} functions reachable, {} branches into panics, {} indirect calls",
            self.roots.join(", "),
            self.reachable,
            self.sites.len(),
            self.indirect.len()
        )?;
        for r in &self.missing {
            writeln!(f, "  root not in the binary: {r}")?;
        }
        let mut per: BTreeMap<(&str, &str), usize> = BTreeMap::new();
        for (func, b) in &self.sites {
            *per.entry((func.as_str(), b.target.as_str())).or_default() += 1;
        }
        for ((func, target), n) in per {
            writeln!(f, "  {n:4} × {func} -> {target}")?;
        }
        for (func, a) in &self.indirect {
            writeln!(f, "  indirect call at {a:#x} in {func}")?;
        }
        Ok(())
    }
}

/// Disassembles `elf`, the loop firmware of `task`, with `arm-none-eabi-objdump` and checks
/// it from [`roots`].
pub fn check_elf(elf: &Path, task: LoopTask) -> Result<PanicReport, SimError> {
    let out = Command::new("arm-none-eabi-objdump")
        .args(["-d", "-C", "--no-show-raw-insn"])
        .arg(elf)
        .output()
        .map_err(|e| SimError::FirmwareStart(format!("arm-none-eabi-objdump: {e}")))?;
    if !out.status.success() {
        return Err(SimError::FirmwareStart(format!(
            "arm-none-eabi-objdump {} ({}): {}",
            elf.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    Ok(CallGraph::parse(&text).check(&roots(task)))
}

#[cfg(test)]
mod tests {
    use super::*;

    const DIS: &str = "\
08000100 <fw::tick>:
 8000100:\tpush\t{r7, lr}
 8000102:\tbl\t8000200 <core::iter::Sum<T>::sum>
 8000106:\tcmp\tr0, #3
 8000108:\tbcs.w\t8000400 <core::panicking::panic_bounds_check>
 800010c:\tb.w\t8000300 <model<_,_>::step+0x4>
 8000110:\tbic\tr0, r0, #1

08000200 <core::iter::Sum<T>::sum>:
 8000200:\tbx\tlr

08000300 <model<_,_>::step>:
 8000300:\tblx\tr3
 8000302:\tbl\t8000500 <core::slice::index::slice_index_fail>
 8000306:\tbeq.n\t8000300 <model<_,_>::step>

08000400 <core::panicking::panic_bounds_check>:
 8000400:\tbl\t8000600 <core::fmt::write>

08000500 <core::slice::index::slice_index_fail>:
 8000500:\tbl\t8000400 <core::panicking::panic_bounds_check>

08000600 <core::fmt::write>:
 8000600:\tblx\tr4

08000700 <unused>:
 8000700:\tbl\t8000400 <core::panicking::panic_bounds_check>
";

    #[test]
    fn finds_the_panics_and_indirect_calls_the_root_reaches() {
        let g = CallGraph::parse(DIS);
        let r = g.check(&["fw::tick"]);
        assert!(r.missing.is_empty());
        // tick, sum, step: the panic entries and what only they reach are not followed.
        assert_eq!(r.reachable, 3);
        let sites: Vec<(&str, &str, u64)> = r
            .sites
            .iter()
            .map(|(f, b)| (f.as_str(), b.target.as_str(), b.addr))
            .collect();
        assert_eq!(
            sites,
            vec![
                ("fw::tick", "core::panicking::panic_bounds_check", 0x8000108),
                (
                    "model<_,_>::step",
                    "core::slice::index::slice_index_fail",
                    0x8000302
                ),
            ]
        );
        assert_eq!(
            r.indirect,
            vec![("model<_,_>::step".to_string(), 0x8000300)]
        );
        assert!(!r.clean());
        // A root that calls nothing that panics is clean; an absent root is not.
        assert!(g.check(&["core::iter::Sum<T>::sum"]).clean());
        let absent = g.check(&["fw::gone"]);
        assert_eq!(absent.missing, vec!["fw::gone".to_string()]);
        assert!(!absent.clean());
    }

    #[test]
    fn reads_branch_mnemonics_and_targets() {
        for m in ["b", "bl", "beq", "bcs", "bhi", "ble"] {
            assert!(is_branch(m), "{m}");
        }
        for m in ["bic", "bfi", "bkpt", "bfc", "blx", "bx"] {
            assert!(!is_branch(m), "{m}");
        }
        assert_eq!(
            branch_target("8000300 <a<b<c>>::d+0x1c>"),
            Some("a<b<c>>::d")
        );
        assert_eq!(branch_target("8000300 <x>"), Some("x"));
    }
}
