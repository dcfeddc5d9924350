// mcscan evaluate MANIFEST --out DIR [--jobs N] [--shard i/n] [--resume]: batch evaluation
// (docs/evaluation.md).
#include <spdlog/spdlog.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>

#include "../command.h"
#include "mcscan/core/progress.h"
#include "mcscan/pipeline/evaluate.h"

namespace mcscan::cli {

void setup_evaluate(CLI::App& app, RunFn& run) {
  struct State {
    std::string manifest, shard;
    pipeline::EvaluateOptions o;
    bool no_run = false;
  };
  auto s = std::make_shared<State>();
  app.add_option("manifest", s->manifest, "Evaluation manifest (YAML, docs/evaluation.md), e.g. evaluation/paper.yaml")
      ->required()
      ->check(CLI::ExistingFile);
  app.add_option("--out", s->o.out_dir, "Output folder: experiments/<id>/result.json, tables (.csv, .md), report.html")->required();
  s->o.jobs = 0;  // not given: one a core (pipeline::EvaluateOptions::jobs)
  app.add_option("--jobs,-j", s->o.jobs,
                 "Experiments run in parallel (child processes; default: one a core, each with one thread)")
      ->check(CLI::Range(1, 256));
  app.add_option("--threads-per-job", s->o.threads_per_job,
                 "Threads each experiment may use (0: the available cores / --jobs, at least 1; passed to the "
                 "children as OPENCV_FOR_THREADS_NUM, MCSCAN_THREADS, OMP_NUM_THREADS; when jobs x threads fit the cores, "
                 "each job's children are pinned to their own cores)")
      ->check(CLI::Range(0, 256));
  app.add_option("--shard", s->shard,
                 "i/n: run only experiments with index % n == i (0 <= i < n; e.g. Slurm's $SLURM_ARRAY_TASK_ID/N); "
                 "a later call without --shard aggregates what the shards wrote");
  app.add_flag("--resume", s->o.resume, "Keep results whose experiment definition is unchanged (same hash); run the rest");
  app.add_flag("--retry-failed", s->o.retry_failed, "With --resume: rerun failed experiments too");
  app.add_flag("--force", s->o.force, "Rerun every selected experiment, even over earlier shard results");
  app.add_flag("--keep-videos", s->o.keep_videos,
               "Keep the simulated stereo videos (~0.4 GB an experiment); by default they are removed once the experiment succeeded");
  app.add_flag("--no-run", s->no_run, "Run nothing: aggregate the results on disk (others are reported missing)");
  app.add_option("--only", s->o.only, "Run only experiments whose id matches (glob, repeatable); the tables cover all");
  app.footer(
      "Examples:\n"
      "  mcscan evaluate evaluation/paper.yaml --out /tmp/e                        # one job a core\n"
      "  mcscan evaluate evaluation/paper.yaml --out /tmp/e --resume               # reuse unchanged results\n"
      "  mcscan evaluate evaluation/paper.yaml --out /tmp/e --shard 0/2            # job array element 0 of 2\n"
      "  mcscan evaluate evaluation/paper.yaml --out /tmp/e                        # aggregate the shards, run what is missing\n"
      "Exit code 0 when every experiment succeeded, 1 when any failed or is missing (all outputs are still written).");
  // `run` is set only when this subcommand is the one parsed (all commands share it).
  app.callback([s, &run] {
  run = [s]() {
    if (!s->shard.empty()) std::tie(s->o.shard_index, s->o.shard_count) = pipeline::parse_shard(s->shard);
    s->o.run = !s->no_run;
    const pipeline::Manifest m = pipeline::load_manifest(s->manifest);
    spdlog::info("{}: {} experiments{}", s->manifest, m.experiments.size(),
                 s->o.shard_count > 1 ? fmt::format(", shard {}/{}", s->o.shard_index, s->o.shard_count) : "");
    ProgressBar bar("evaluate", 10.0);
    const auto summary = pipeline::evaluate(m, s->o, [&](const pipeline::EvaluateProgress& p) {
      const std::size_t total = p.done + p.failed + p.left + p.running;
      bar.update(p.done + p.failed, total,
                 fmt::format("done {} failed {} left {} running {}", p.done, p.failed, p.left, p.running));
    });
    bar.finish();
    for (const auto& oc : summary.outcomes)
      if (oc.status == pipeline::Status::Failed)
        std::fprintf(stderr, "failed: %s%s: %s\n", oc.id.c_str(), oc.reused ? " (earlier run)" : "", oc.message.c_str());
    std::printf("%zu of %zu experiments selected: %zu ran, %zu reused, %zu ok, %zu failed, %zu missing\n", summary.selected,
                summary.total, summary.ran, summary.reused, summary.ok, summary.failed, summary.missing);
    if (summary.shards_detected) std::printf("reused the results of earlier --shard runs (use --force to rerun)\n");
    std::printf("per-experiment results and logs: %s/experiments/<id>/\n", s->o.out_dir.c_str());
    if (!summary.aggregated) {
      std::printf("shard %d/%d done; aggregate with: mcscan evaluate %s --out %s\n", s->o.shard_index, s->o.shard_count,
                  s->manifest.c_str(), s->o.out_dir.c_str());
    } else {
      // Where everything is, then the tables themselves last (results.md: Table 1, Table 2, NCC,
      // sessions, failures), so that they are what the screen ends with.
      std::printf("wrote:\n");
      for (const auto& w : summary.written) std::printf("  %s\n", w.c_str());
      for (const auto& w : summary.written)
        if (std::filesystem::path(w).filename() == "results.md") {
          std::ifstream f(w);
          std::printf("\n%s\n", std::string(std::istreambuf_iterator<char>(f), {}).c_str());
        }
    }
    return summary.failed + summary.missing == 0 ? 0 : 1;
  };
  });
}

}  // namespace mcscan::cli
