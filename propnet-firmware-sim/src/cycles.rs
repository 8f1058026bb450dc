//! Estimated Cortex-M4 cycles of firmware code, from what QEMU executed.
//!
//! QEMU counts instructions, not cycles. This module replays QEMU's execution log
//! (`-d exec,nochain`: one line per translation block executed, with its start address)
//! against the ELF's disassembly (`arm-none-eabi-objdump -d`): each block is the run of
//! instructions from its start to its first branch, and each instruction is charged the
//! cycles of the Cortex-M4 Technical Reference Manual (r0p1, tables 3-1 and 7-1):
//!
//! - data processing, `MUL`, `IT`, FPU `VADD`/`VSUB`/`VMUL`/`VMOV`/`VCMP`/`VCVT`/`VMRS`: 1;
//!   `MLA`/`MLS`: 2; `SDIV`/`UDIV`: 7 (the TRM gives 2–12);
//! - `VMLA`/`VMLS`/`VNMLA`/`VNMLS`/`VFMA`/`VFMS`: 3; `VDIV`/`VSQRT`: 14;
//! - single loads and stores (`LDR`, `STR`, `VLDR`, `VSTR`, and their forms): 2, but a run of
//!   `k` of them back to back takes `k + 1` (the TRM's pipelining of neighbouring loads and
//!   stores); `LDM`/`STM`/`PUSH`/`POP`/`VLDM`/`VSTM`/`VPUSH`/`VPOP`: 1 + registers;
//! - branches: 1 if not taken, 1 + P if taken (the next block executed does not start right
//!   after the branch), with the pipeline refill P = 2 (the TRM gives 1–3); `TBB`/`TBH`:
//!   2 + P.
//!
//! Assumptions (the STM32F405 at 168 MHz has 5 flash wait states): the ART accelerator
//! serves instruction fetches without wait states (loops of a few hundred bytes stay in its
//! 1 KB cache) and data is read without wait states (the workspace is in SRAM; the blob in
//! flash is read through the ART's data cache, or copied to SRAM at boot — a
//! microcontroller model is 8 KB). Interrupts (SysTick wraps) are charged like other code.

use std::collections::BTreeMap;

/// QEMU's guest page for Arm system emulation: 1 KiB (a translation block stays in one).
const PAGE_BITS: u32 = 10;

/// Pipeline refill after a taken branch (the TRM's P, 1–3).
pub const REFILL: u64 = 2;

/// What an instruction costs, by class.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Class {
    /// Integer data processing, multiplies, `IT`.
    Alu,
    /// FPU arithmetic of one cycle (add, multiply, moves, compares, conversions).
    FpSimple,
    /// FPU multiply-accumulate (3 cycles).
    FpMac,
    /// FPU divide and square root (14 cycles).
    FpLong,
    /// Single load or store (2, or 1 when pipelined with the one before).
    LoadStore,
    /// Multiple load or store (1 + registers).
    Multiple,
    /// Branch.
    Branch,
}

/// One instruction of the disassembly.
#[derive(Clone, Debug)]
struct Insn {
    addr: u64,
    size: u64,
    class: Class,
    /// Cycles before any pipelining or branch penalty.
    base: u64,
    /// A branch, or a write to `pc`, that ends QEMU's translation block.
    ends_block: bool,
}

/// The class and base cycles of `mnemonic` with `operands`.
fn classify(mnemonic: &str, operands: &str) -> (Class, u64, bool) {
    let m = mnemonic.trim_end_matches(".w").trim_end_matches(".n");
    let regs = || operands.matches(',').count() as u64 + 1;
    let writes_pc = operands.contains("pc");
    if let Some(op) = m.strip_prefix('v') {
        // By prefix: a condition suffix (inside an IT block) or a type suffix may follow.
        let any = |ps: &[&str]| ps.iter().any(|p| op.starts_with(p));
        return if any(&["nmla", "nmls", "mla", "mls", "fma", "fms", "fnma", "fnms"]) {
            (Class::FpMac, 3, false)
        } else if any(&["div", "sqrt"]) {
            (Class::FpLong, 14, false)
        } else if any(&["ldr", "str"]) {
            (Class::LoadStore, 2, false)
        } else if any(&["ldm", "stm", "push", "pop"]) {
            (Class::Multiple, 1 + regs(), false)
        } else {
            (Class::FpSimple, 1, false)
        };
    }
    if m == "tbb" || m == "tbh" {
        return (Class::Branch, 2, true);
    }
    if is_branch(m) {
        return (Class::Branch, 1, true);
    }
    if m.starts_with("push") || m.starts_with("pop") || m.starts_with("ldm") || m.starts_with("stm")
    {
        return (
            Class::Multiple,
            1 + regs(),
            m.starts_with("pop") && writes_pc,
        );
    }
    if m.starts_with("ldr") || m.starts_with("str") {
        let to_pc = m.starts_with("ldr") && operands.split(',').next() == Some("pc");
        return (Class::LoadStore, 2, to_pc);
    }
    let base = match m {
        "mla" | "mls" => 2,
        "sdiv" | "udiv" => 7,
        _ => 1,
    };
    let to_pc = operands.split(',').next() == Some("pc");
    (Class::Alu, base, to_pc)
}

/// A branch: `b`, `bl`, `b<cc>` ([`crate::panics`]' reading), or `bx`, `blx`, `cbz`, `cbnz`.
fn is_branch(m: &str) -> bool {
    crate::panics::is_branch(m) || matches!(m, "bx" | "blx" | "cbz" | "cbnz")
}

/// The disassembly as instructions in address order, and each function's start.
struct Program {
    insns: Vec<Insn>,
    index: BTreeMap<u64, usize>,
    functions: BTreeMap<u64, String>,
}

impl Program {
    fn parse(disassembly: &str) -> Self {
        let mut insns = Vec::new();
        let mut functions = BTreeMap::new();
        for line in disassembly.lines() {
            if let Some((a, name)) = crate::panics::header(line) {
                functions.insert(a, name);
                continue;
            }
            let Some((addr, mnemonic, operands)) = crate::panics::instruction(line) else {
                continue;
            };
            if mnemonic.is_empty() || mnemonic.starts_with('.') {
                continue;
            }
            let (class, base, ends_block) = classify(mnemonic, operands);
            insns.push(Insn {
                addr,
                size: 2,
                class,
                base,
                ends_block,
            });
        }
        insns.sort_by_key(|i| i.addr);
        for k in 1..insns.len() {
            let gap = insns[k].addr - insns[k - 1].addr;
            insns[k - 1].size = if gap == 4 { 4 } else { 2 };
        }
        let index = insns.iter().enumerate().map(|(k, i)| (i.addr, k)).collect();
        Program {
            insns,
            index,
            functions,
        }
    }

    /// The instructions of the block starting at `pc`: up to its first branch, and within
    /// the guest page of `pc` (QEMU's Arm pages are 1 KiB; a block never crosses one).
    fn block(&self, pc: u64) -> &[Insn] {
        let Some(&k) = self.index.get(&pc) else {
            return &[];
        };
        let rest = &self.insns[k..];
        let page = pc >> PAGE_BITS;
        let end = rest
            .iter()
            .take(512)
            .position(|i| i.ends_block || (i.addr + i.size - 1) >> PAGE_BITS != page)
            .map_or(rest.len().min(512), |e| e + 1);
        let end = match rest.get(end - 1) {
            Some(i) if !i.ends_block && end > 1 && (i.addr + i.size - 1) >> PAGE_BITS != page => {
                end - 1
            }
            _ => end,
        };
        &rest[..end]
    }
}

/// Instructions and estimated cycles of the calls of one function (callees included).
#[derive(Clone, Debug, Default)]
pub struct Estimate {
    /// Instructions executed.
    pub instructions: u64,
    /// Estimated cycles.
    pub cycles: u64,
    /// Instructions and cycles per class.
    pub mix: BTreeMap<Class, (u64, u64)>,
    /// Instructions and cycles per function executed (a flat profile: each instruction is
    /// charged to the function whose code holds it, callees apart).
    pub functions: BTreeMap<String, (u64, u64)>,
}

impl Estimate {
    /// Cycles per instruction.
    pub fn cpi(&self) -> f64 {
        self.cycles as f64 / self.instructions.max(1) as f64
    }

    /// The `n` functions of most cycles: (name, instructions, cycles), most first.
    pub fn top_functions(&self, n: usize) -> Vec<(&str, u64, u64)> {
        let mut v: Vec<_> = self
            .functions
            .iter()
            .map(|(f, &(i, c))| (f.as_str(), i, c))
            .collect();
        v.sort_by_key(|&(f, _, c)| (core::cmp::Reverse(c), f));
        v.truncate(n);
        v
    }
}

/// Start addresses of the executed blocks, in order, from QEMU's `-d exec,nochain` log (the
/// second field in brackets of each `Trace` line).
pub fn exec_pcs(log: &str) -> Vec<u64> {
    log.lines()
        .filter_map(|l| {
            let inner = l.split_once('[')?.1;
            let pc = inner.split('/').nth(1)?;
            u64::from_str_radix(pc, 16).ok()
        })
        .collect()
}

/// The estimates of each call of the functions `roots` (everything executed from a call's
/// entry until it returns to its caller, callees included), over the executed blocks `pcs`.
pub fn estimate(disassembly: &str, pcs: &[u64], roots: &[&str]) -> Vec<(String, Estimate)> {
    let prog = Program::parse(disassembly);
    let starts: Vec<Option<u64>> = roots
        .iter()
        .map(|r| {
            prog.functions
                .iter()
                .find(|(_, n)| n.as_str() == *r)
                .map(|(a, _)| *a)
        })
        .collect();
    let mut out: Vec<(String, Estimate)> = roots
        .iter()
        .map(|r| (r.to_string(), Estimate::default()))
        .collect();
    // The root being executed, and the address its call returns to.
    let mut active: Option<(usize, u64)> = None;
    for (k, &pc) in pcs.iter().enumerate() {
        if let Some((_, ret)) = active {
            if pc == ret {
                active = None;
            }
        }
        if active.is_none() {
            if let Some(r) = starts.iter().position(|s| *s == Some(pc)) {
                // The caller's block ends with the call: the return is right after it.
                let ret = k
                    .checked_sub(1)
                    .and_then(|p| prog.block(pcs[p]).last())
                    .map_or(0, |i| i.addr + i.size);
                active = Some((r, ret));
            }
        }
        let Some((r, _)) = active else {
            continue;
        };
        let block = prog.block(pc);
        let next = pcs.get(k + 1).copied();
        let e = &mut out[r].1;
        let holder = prog
            .functions
            .range(..=pc)
            .next_back()
            .map_or("?", |(_, f)| f);
        let (mut bi, mut bc) = (0, 0);
        let mut prev_ls = false;
        for (j, i) in block.iter().enumerate() {
            let mut c = i.base;
            if i.class == Class::LoadStore {
                if prev_ls {
                    c = 1;
                }
                prev_ls = true;
            } else {
                prev_ls = false;
            }
            if j + 1 == block.len() && i.ends_block && next.is_some_and(|n| n != i.addr + i.size) {
                c += REFILL;
            }
            e.instructions += 1;
            e.cycles += c;
            bi += 1;
            bc += c;
            let m = e.mix.entry(i.class).or_default();
            m.0 += 1;
            m.1 += c;
        }
        if bi > 0 {
            let f = e.functions.entry(holder.to_string()).or_default();
            f.0 += bi;
            f.1 += bc;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const DIS: &str = "\
08000080 <main>:
 8000080:\tbl\t8000100 <fw::tick>
 8000084:\tb.n\t8000300 <other>

08000100 <fw::tick>:
 8000100:\tvldr\ts0, [r0]
 8000104:\tvldr\ts1, [r1]
 8000108:\tvmla.f32\ts2, s0, s1
 800010c:\tsubs\tr2, #1
 800010e:\tbne.n\t8000100 <fw::tick>
 8000110:\tbl\t8000200 <k::f>
 8000114:\tpop\t{r4, pc}

08000200 <k::f>:
 8000200:\tvdiv.f32\ts0, s0, s1
 8000204:\tbx\tlr

08000300 <other>:
 8000300:\tadds\tr0, #1
 8000302:\tbx\tlr
";

    #[test]
    fn charges_the_trm_cycles_to_the_reachable_code() {
        // main calls the root: the loop twice (taken, then not), the call, the callee, the
        // return to main; then main goes on to `other`, which is not charged.
        let pcs = [
            0x8000080, 0x8000100, 0x8000100, 0x8000110, 0x8000200, 0x8000114, 0x8000084, 0x8000300,
        ];
        let est = estimate(DIS, &pcs, &["fw::tick"]);
        let e = &est[0].1;
        // Loop body: vldr 2, vldr 1 (pipelined), vmla 3, subs 1, bne 1 (+2 if taken).
        let taken = 2 + 1 + 3 + 1 + 1 + REFILL;
        let not_taken = 2 + 1 + 3 + 1 + 1;
        // bl (taken) 1 + P; vdiv 14; bx 1 + P; pop {r4, pc} 1 + 2 registers + P (it returns
        // to main).
        let rest = (1 + REFILL) + 14 + (1 + REFILL) + (3 + REFILL);
        assert_eq!(e.cycles, taken + not_taken + rest);
        assert_eq!(e.instructions, 5 + 5 + 1 + 2 + 1);
        assert_eq!(e.mix[&Class::FpMac], (2, 6));
        assert_eq!(e.mix[&Class::FpLong], (1, 14));
        // The flat profile: the callee's two instructions are its own, the rest the root's.
        assert_eq!(e.functions["k::f"], (2, 14 + 1 + REFILL));
        assert_eq!(e.functions["fw::tick"], (12, e.cycles - (14 + 1 + REFILL)));
        assert_eq!(
            e.top_functions(1),
            vec![("fw::tick", 12, e.cycles - 15 - REFILL)]
        );
    }

    #[test]
    fn reads_the_exec_log() {
        let log = "Trace 0: 0x7f00 [00800408/08000400/00000110/ff020200] Reset\n\
                   Trace 0: 0x7f01 [00800408/0800bdde/00000110/ff020200] DefaultPreInit\n";
        assert_eq!(exec_pcs(log), vec![0x8000400, 0x800bdde]);
    }
}
