#pragma once
// One error path for every command (README "Exit codes"): bad option or missing input file ->
// exit 2 with the error and that option's one-line help; job failure -> 1; poor result -> 3.
// Applied to the whole CLI11 tree after the command table is set up, so commands added later get
// the same behaviour without code of their own.
#include <CLI/CLI.hpp>
#include <functional>
#include <initializer_list>
#include <utility>
#include <string>

namespace mcscan::cli {

inline constexpr int kExitOk = 0;
inline constexpr int kExitFailed = 1;      ///< the job failed: unreadable input data, write error, internal error
inline constexpr int kExitUsage = 2;       ///< bad command line: option, value or missing input file
inline constexpr int kExitPoorResult = 3;  ///< the job ran but its result is not usable (documented per command)

/// Adds the checks every option of a kind gets, on `app` and all its subcommands: numbers
/// (FLOAT) must be finite; unsigned integers (UINT, e.g. --seed) must be plain digits within
/// 0..2^64-1 (CLI11 would wrap "-1" and saturate "1e20").
void harden_options(CLI::App& app);

/// Records that `option` sets the options-struct field `field` although its name says otherwise
/// (`--rate` sets `measured_rate_hz`): an InvalidArgument naming that field then shows this
/// option's help line. Returns `option` (chains in add_option(...)).
CLI::Option* sets_field(CLI::Option* option, const std::string& field);
/// The same for several options of `app`, by name: {{"--noise", "image_noise_sigma"}, ...}.
void sets_fields(CLI::App& app, std::initializer_list<std::pair<const char*, const char*>> option_field);

/// Reports a CLI11 parse error for `argv` (the command is found from argv): the message, the
/// one-line help of the option it names and where to read the rest. Returns the exit code.
int report_parse_error(CLI::App& app, int argc, char** argv, const CLI::ParseError& e);

/// Runs `run` (the parsed command's job) and maps its exceptions to exit codes, printing the
/// message (and, for a bad option value or a missing input file, that option's help line).
int run_reporting_errors(CLI::App& app, const std::function<int()>& run);

}  // namespace mcscan::cli
