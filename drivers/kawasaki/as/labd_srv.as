; labd command channel server: a background PC program for the F60 (AS language).
; It speaks PROTOCOL.md ("Command channel"): one LF-terminated request line in, one reply line out.
;
;   load:   LOAD labd_srv.as   (KIDE, or a USB stick at the pendant)   together with rb_rtc.as
;   run:    PCEXECUTE 1: labd_srv          (or list it in AUTOSTART.PC to start at power-on)
;   stop:   PCABORT 1:
;
; Heartbeat: TCP_RECV waits at most labd_hbtmo seconds. If nothing arrives in that time while a
; robot program runs, the robot is held (MC HOLD) and the connection is dropped; labd reconnects.
; Any socket error closes the socket and the program listens again.
;
; Checks made here: the LABD1 tag, seq 1-4 decimal digits (ERR 10), the line length (ERR 13),
; the command (ERR 11), no extra arguments (ERR 12), the RTC action and the labd_hbtmo range
; (ERR 12), known variable names (ERR 31). Not made here, because AS has no cheap way to: the
; variable name pattern and a numeric SET value (VAL() reads garbage as 0); the Python client
; (protocol.make_request) refuses those before sending. TCP_RECV returns whatever segment has
; arrived, so the client sends one request at a time and never a line over 254 bytes.
;
; Not run on a controller by the author: check the switch names used in 'status' against the AS
; manual of your controller software before the first trial (see README, "Loading the AS programs").
.PROGRAM labd_srv()
  port = 49200
  max_len = 255
  labd_hbtmo = 2
  labd_trial = 0
  labd_speed = 10
  labd_rtc = 0
  labd_busy = 0
  $labd_prog = "-"
  estop_di = 1001 ; dedicated input wired to the E-stop relay monitor (lab wiring: check it)
  WHILE TRUE DO
    CALL labd_listen
    IF sock >= 0 THEN
      CALL labd_serve
      TCP_CLOSE ret, sock
    END
    TCP_END_LISTEN ret, port
    TWAIT 0.5
  END
.END

.PROGRAM labd_listen()
  ; listen and accept one client; sock < 0 when nothing connected within 60 s
  TCP_LISTEN ret, port
  IF ret < 0 THEN
    sock = -1
    RETURN
  END
  TCP_ACCEPT sock, port, 60, ip[1]
.END

.PROGRAM labd_serve()
  ; serve requests until an error or a heartbeat timeout
  WHILE TRUE DO
    .n = 0
    TCP_RECV rret, sock, $rx[1], .n, labd_hbtmo, max_len
    IF rret < 0 OR .n <= 0 THEN
      IF TASK(1) == 1 THEN
        MC HOLD ; heartbeat lost while a robot program runs
      END
      RETURN
    END
    $line = $rx[1]
    CALL labd_handle
    $tx[1] = $reply + $CHR(10)
    TCP_SEND sret, sock, $tx[1], 1, 1
    IF sret < 0 THEN
      RETURN
    END
  END
.END

.PROGRAM labd_handle()
  ; parse $line -> $reply (without the LF)
  .$l = $line
  CALL labd_strip(.$l)
  .$ver = $DECODE(.$l, " ", 0)
  .$sp = $DECODE(.$l, " ", 1)
  $seq = $DECODE(.$l, " ", 0)
  .$sp = $DECODE(.$l, " ", 1)
  .$cmd = $DECODE(.$l, " ", 0)
  .$sp = $DECODE(.$l, " ", 1)
  .$arg1 = $DECODE(.$l, " ", 0)
  .$sp = $DECODE(.$l, " ", 1)
  .$arg2 = .$l
  .digits = LEN($seq) > 0 AND LEN($seq) <= 4
  FOR .i = 1 TO LEN($seq)
    .c = ASC($MID($seq, .i, 1))
    IF .c < 48 OR .c > 57 THEN
      .digits = FALSE
    END
  END
  IF .$ver <> "LABD1" OR NOT .digits THEN
    $seq = "0"
    $reply = "LABD1 0 ERR 10 expected LABD1 <seq> <COMMAND>"
    RETURN
  END
  $ok = "LABD1 " + $seq + " OK"
  $err = "LABD1 " + $seq + " ERR "
  IF LEN($line) > 254 THEN
    $reply = $err + "13 line is longer than 254 bytes"
    RETURN
  END
  ; argument counts: GET and RTC take one, SET two (its value has no space), the rest none
  .extra = FALSE
  IF .$cmd == "GET" OR .$cmd == "RTC" THEN
    .extra = LEN(.$arg1) == 0 OR LEN(.$arg2) > 0
  ELSEIF .$cmd == "SET" THEN
    .extra = LEN(.$arg2) == 0 OR INSTR(.$arg2, " ") > 0
  ELSE
    .extra = LEN(.$arg1) > 0
  END
  IF .extra THEN
    $reply = $err + "12 wrong number of arguments for " + .$cmd
    RETURN
  END
  IF .$cmd == "PING" THEN
    $reply = $ok + " PONG"
  ELSEIF .$cmd == "STATUS" THEN
    CALL labd_status
  ELSEIF .$cmd == "WHERE" THEN
    CALL labd_where
  ELSEIF .$cmd == "RESET" THEN
    MC HOLD
    TWAIT 0.2 ; the hold must take effect before the kill, as Kawasaki's ROS driver waits
    MC KILL
    labd_rtc = 0
    labd_busy = 0
    $labd_prog = "-"
    $reply = $ok
  ELSEIF .$cmd == "ERESET" THEN
    IF SIG(estop_di) THEN
      $reply = $err + "20 ERESET: emergency stop is still pressed"
    ELSE
      MC ERESET
      $reply = $ok
    END
  ELSEIF .$cmd == "HOLD" THEN
    MC HOLD
    $reply = $ok
  ELSEIF .$cmd == "HOME" THEN
    CALL labd_ready
    IF LEN($reply) == 0 THEN
      MC EXECUTE rb_home
      $reply = $ok
    END
  ELSEIF .$cmd == "RTC" THEN
    IF .$arg1 == "START" THEN
      CALL labd_ready
      IF LEN($reply) == 0 THEN
        MC EXECUTE rb_rtc1
        $reply = $ok
      END
    ELSEIF .$arg1 == "STOP" THEN
      ; the arm stays where the last compensation put it; the next RTC START re-teaches
      ; #rtchome1 with HERE
      MC HOLD
      TWAIT 0.2 ; as RESET
      MC KILL
      labd_rtc = 0
      $labd_prog = "-"
      $reply = $ok
    ELSE
      $reply = $err + "12 RTC takes START or STOP"
    END
  ELSEIF .$cmd == "GET" THEN
    CALL labd_get(.$arg1)
  ELSEIF .$cmd == "SET" THEN
    CALL labd_set(.$arg1, .$arg2)
  ELSE
    $reply = $err + "11 unknown command"
  END
.END

.PROGRAM labd_strip(.$s)
  ; drop a trailing CR or LF
  WHILE LEN(.$s) > 0 DO
    .$last = $RIGHT(.$s, 1)
    IF .$last <> $CHR(10) AND .$last <> $CHR(13) THEN
      RETURN
    END
    .$s = $LEFT(.$s, LEN(.$s) - 1)
  END
.END

.PROGRAM labd_ready()
  ; $reply = "" when a robot program may start, else the ERR reply
  $reply = ""
  IF SIG(estop_di) THEN
    $reply = $err + "20 emergency stop is pressed"
  ELSEIF ERROR <> 0 THEN
    $reply = $err + "20 controller error " + $ENCODE(/D, ERROR) + " send ERESET"
  ELSEIF NOT SWITCH(POWER) THEN
    $reply = $err + "20 motor power is off"
  ELSEIF TASK(1) == 1 THEN
    $reply = $err + "20 a robot program is already running"
  END
.END

.PROGRAM labd_status()
  .$mode = "TEACH"
  IF SWITCH(REPEAT) THEN
    .$mode = "REPEAT"
  END
  .$s = $ok + " mode=" + .$mode
  .$s = .$s + " motor=" + $ENCODE(/D, -SWITCH(POWER))
  .$s = .$s + " estop=" + $ENCODE(/D, -SIG(estop_di))
  .$s = .$s + " hold=" + $ENCODE(/D, -(NOT SWITCH(RUN)))
  .$s = .$s + " error=" + $ENCODE(/D, ABS(ERROR))
  .$s = .$s + " rtc=" + $ENCODE(/D, labd_rtc)
  .$s = .$s + " prog=" + $labd_prog
  .$s = .$s + " busy=" + $ENCODE(/D, labd_busy)
  $reply = .$s
.END

.PROGRAM labd_where()
  ; XYZOAT (mm, deg) then JT1..JT6 (deg), 4 decimals
  DECOMPOSE .x[1] = HERE
  DECOMPOSE .j[1] = #HERE
  .$s = $ok
  FOR .i = 1 TO 6
    .$s = .$s + " " + $ENCODE(/F0.4, .x[.i])
  END
  FOR .i = 1 TO 6
    .$s = .$s + " " + $ENCODE(/F0.4, .j[.i])
  END
  $reply = .$s
.END

.PROGRAM labd_get(.$name)
  IF .$name == "labd_hbtmo" THEN
    .v = labd_hbtmo
  ELSEIF .$name == "labd_trial" THEN
    .v = labd_trial
  ELSEIF .$name == "labd_speed" THEN
    .v = labd_speed
  ELSE
    $reply = $err + "31 no shared variable " + .$name
    RETURN
  END
  $reply = $ok + " " + .$name + " " + $ENCODE(/F0.6, .v)
.END

.PROGRAM labd_set(.$name, .$value)
  .v = VAL(.$value)
  IF .$name == "labd_hbtmo" THEN
    IF .v <= 0 OR .v > 600 THEN
      $reply = $err + "12 labd_hbtmo must be in (0, 600]"
      RETURN
    END
    labd_hbtmo = .v
  ELSEIF .$name == "labd_trial" THEN
    labd_trial = .v
  ELSEIF .$name == "labd_speed" THEN
    labd_speed = .v
  ELSE
    $reply = $err + "31 no shared variable " + .$name
    RETURN
  END
  $reply = $ok + " " + .$name + " " + $ENCODE(/F0.6, .v)
.END
