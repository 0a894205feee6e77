# What every study's cells.sh shares (sourced; the study sets root, study, plan, out, total):
# a worktree of the plan's commit, a run folder seeded with the committed cells, one background
# process, and copying the finished cells back. A cell is written whole the moment it finishes
# and a run skips the cells already in its folder, so a stopped study goes on where it was; a
# cell cut off mid-way continues from its phases, checkpoints and finished evaluations (its
# folder under $out/cache/partial), where the code that runs it has main's mid-cell resume
# (the paper-budget and strong-behaviors worktrees: their worktree.patch).
cells=$root/results/$study/cells
wt=${WORKTREE:-/tmp/mbmarl-$study-$plan}

# results/$study/worktree.patch, where there is one: a fix the plan's commit needs to run at all
# (a crash, or a cell longer than a working session that could never finish; nothing that
# changes a cell's numbers), applied once to the worktree
cells_prepare() {
    [ -d "$wt/src" ] || git -C "$root" worktree add -f "$wt" "$plan" --detach
    local patch=$root/results/$study/worktree.patch
    if [ -f "$patch" ] && ! git -C "$wt" apply --reverse --check "$patch" 2>/dev/null; then
        git -C "$wt" apply "$patch"
    fi
    if [ -f "$root/results/$study/reproduce.json" ]; then  # cells made earlier
        mkdir -p "$out/cells"
        cp -n "$root/results/$study/reproduce.json" "$out/"
        cp -n "$cells"/*.json "$out/cells/" 2>/dev/null || true
    fi
}

# cells_launch OPEN CLOSE ARGS...: `mbmarl reproduce --study $study ARGS --out $out` from the
# worktree, inside the shell loop OPEN ... CLOSE (ARGS may name its variables, written '$x');
# DRY=1 prints the command instead
cells_launch() {
    local open=$1 close=$2
    shift 2
    local run="cd '$wt' && $open PYTHONPATH='$wt/src' nice -n 5 '$root/.venv/bin/mbmarl' \
reproduce --study $study $* --out '$out' || exit; $close"
    if [ -n "${DRY:-}" ]; then echo "$run"; return; fi
    setsid nohup bash -c "$run" >> "$out.log" 2>&1 &
    echo "started: log $out.log"
}

cells_collect() {
    mkdir -p "$cells"
    cp -n "$out"/cells/*.json "$cells/" 2>/dev/null || true
    [ -f "$out/reproduce.json" ] && cp -n "$out/reproduce.json" "$root/results/$study/"
    echo "$(ls "$cells"/*.json 2>/dev/null | wc -l) of $total cells"
}
