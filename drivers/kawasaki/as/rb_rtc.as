; labd robot programs for the F60 (AS language): RTC mode and the home move.
; Load with labd_srv.as; labd_srv starts them (MC EXECUTE) on "RTC START" and "HOME".
;
; rb_rtc1 follows the activation sequence of Kawasaki's KRNX ROS driver (khi_robot): teach the
; RTC home at the current pose, settle there with ACCURACY FINE, then switch RTC on and keep
; re-issuing the move to #rtchome1 with ACCURACY ALWAYS, so the controller adds the compensation
; that labd streams through krnx_SendRtcCompData every 4 ms. The program never turns RTC off:
; labd ends a trial with HOLD then KILL, which leaves the arm where the last compensation put it.

.PROGRAM rb_rtc1()
  $labd_prog = "rb_rtc1"
  HERE #rtchome1
  ACCURACY 1 FINE
  JMOVE #rtchome1
  ACCURACY 0 ALWAYS
  RTC_SW 1: ON
  labd_rtc = 1
1 JMOVE #rtchome1
  GOTO 1
.END

.PROGRAM rb_home()
  ; a slow joint move to #labd_home (teach it once: HERE #labd_home at the pendant)
  $labd_prog = "rb_home"
  labd_busy = 1
  SPEED labd_speed ALWAYS
  ACCURACY 1 FINE
  JMOVE #labd_home
  BREAK
  labd_busy = 0
  $labd_prog = "-"
.END
