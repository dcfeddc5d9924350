// The served ultrasound: an OpenIGTLink server as PlusServer's: IMAGE messages (8-bit B-mode,
// device Image_Reference, the frame's wall-clock timestamp, pixel spacing) to every client.
#include <sys/socket.h>
#include <unistd.h>
#include <poll.h>

#include <chrono>
#include <mutex>
#include <thread>
#include <vector>

#include "../backends/igtl_wire.h"
#include "mcscan/live/hardware_backends.h"
#include "served_world.h"

namespace mcscan::live::serve {
namespace {

class IgtlPart : public Part {
 public:
  IgtlPart(ServedWorld& w, const SimDvrkServeOptions& o) : w_(w), o_(o) {
    std::string why;
    listen_fd_ = igtl_wire::listen_on(o.igtl_port, why);
    if (listen_fd_ < 0)
      throw HardwareError("OpenIGTLink server: cannot listen on port " + std::to_string(o.igtl_port) + ": " + why);
  }
  ~IgtlPart() override {
    for (int fd : clients_) close(fd);
    if (listen_fd_ >= 0) close(listen_fd_);
  }

  void run(std::atomic<bool>& stop) override {
    std::thread acceptor([&] { accept_loop(stop); });
    const double fps = o_.ultrasound_fps;
    std::size_t k = 0;
    while (!stop) {
      const double due = w_.start_utc_s + static_cast<double>(k) / fps;
      const double wait = due - wall_clock_s();
      if (wait > 0) std::this_thread::sleep_for(std::chrono::duration<double>(std::min(wait, 0.1)));
      if (wall_clock_s() < due) continue;
      const auto behind = static_cast<std::size_t>((wall_clock_s() - w_.start_utc_s) * fps);
      if (behind > k) k = behind;
      const double t = w_.start_utc_s + static_cast<double>(k) / fps;
      ++k;
      if (FaultState::active(w_.faults.close_igtl_until)) {
        drop_clients("closed (fault)");
        continue;
      }
      {
        std::lock_guard<std::mutex> lock(mu_);
        if (clients_.empty()) continue;
      }
      const cv::Mat img = w_.world.ultrasound_image_at(w_.t_frames(t), w_.cam_from_transducer(), k);
      const auto& p = w_.world.probe();
      auto msg = igtl_wire::pack_image(img, o_.igtl_device, t, p.spacing_u_mm(), p.spacing_v_mm());
      std::lock_guard<std::mutex> lock(mu_);
      for (auto it = clients_.begin(); it != clients_.end();) {
        if (igtl_wire::write_all(*it, msg->GetPackPointer(), msg->GetPackSize())) {
          ++it;
        } else {
          close(*it);
          it = clients_.erase(it);
          w_.say("igtl client left");
        }
      }
    }
    acceptor.join();
  }

 private:
  void drop_clients(const std::string& why) {
    std::lock_guard<std::mutex> lock(mu_);
    for (int fd : clients_) {
      shutdown(fd, SHUT_RDWR);
      close(fd);
      w_.say("igtl client " + why);
    }
    clients_.clear();
  }

  void accept_loop(std::atomic<bool>& stop) {
    while (!stop) {
      pollfd pf{listen_fd_, POLLIN, 0};
      if (poll(&pf, 1, 100) <= 0) continue;
      const int fd = accept(listen_fd_, nullptr, nullptr);
      if (fd < 0) continue;
      if (FaultState::active(w_.faults.close_igtl_until)) {  // refusing while the fault lasts
        close(fd);
        continue;
      }
      std::lock_guard<std::mutex> lock(mu_);
      clients_.push_back(fd);
      w_.say("igtl client connected");
    }
  }

  ServedWorld& w_;
  SimDvrkServeOptions o_;
  int listen_fd_ = -1;
  std::mutex mu_;
  std::vector<int> clients_;
};

}  // namespace

std::unique_ptr<Part> make_igtl_part(ServedWorld& w, const SimDvrkServeOptions& o) {
  return std::make_unique<IgtlPart>(w, o);
}

}  // namespace mcscan::live::serve
